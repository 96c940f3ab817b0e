# Constant torque over the whole run (field: bias.amplitude [N m]).
defaults:
  - /schema/disturbance@_here_
  - _self_
name: bias
profiles: [bias]
