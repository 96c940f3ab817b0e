# Constant torque switched on at step.t_on (fields: step.amplitude [N m], step.t_on [s]).
defaults:
  - /schema/disturbance@_here_
  - _self_
name: step
profiles: [step]
