# @package _global_
# Without the disturbance observer (18): τ_o gets no compensation of d̂.
controller:
  observer: false
