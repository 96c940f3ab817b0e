# @package _global_
# Without the probing signal (37) (persistence of excitation only from the tracking itself).
controller:
  exploration: false
