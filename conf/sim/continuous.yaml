# All states (pose, velocity, observer, critic, actor, Γ, reference) integrated together as
# one stiff ODE by Rodas4 with error control; signals sampled every dt.
defaults:
  - base_sim
  - _self_
mode: continuous
T: 20.0
dt: 0.005
