# @package _global_
# Without the feedforward term (24) built from η̇_d.
controller:
  feedforward: false
