# All states (pose, velocity, observer, critic, actor, Γ, reference) integrated together as
# one stiff ODE by Rodas4 with error control; signals sampled every dt.
defaults:
  - /schema/sim@_here_
  - _self_
mode: continuous
T: 20.0
dt: 0.005
