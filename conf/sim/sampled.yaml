# A digital controller at 1/dt Hz with zero-order hold: measurements sampled at each tick, the
# torque held until the next; the plant (and the controller's internal laws, driven by the
# held measurements) integrated between ticks.
defaults:
  - /schema/sim@_here_
  - _self_
mode: sampled
T: 20.0
dt: 0.005
