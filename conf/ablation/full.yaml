# @package _global_
# The controller as configured (the reference row of an ablation).
