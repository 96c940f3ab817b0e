# Constant torque over the whole run (field: bias.amplitude [N m]).
defaults:
  - base_disturbance
  - _self_
name: bias
profiles: [bias]
