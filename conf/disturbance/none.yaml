# No disturbance: the nominal plant.
defaults:
  - base_disturbance
  - _self_
name: none
profiles: [none]
