# Constant torque switched on at step.t_on (fields: step.amplitude [N m], step.t_on [s]).
defaults:
  - base_disturbance
  - _self_
name: step
profiles: [step]
