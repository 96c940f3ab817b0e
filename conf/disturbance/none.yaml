# No disturbance: the nominal plant.
defaults:
  - /schema/disturbance@_here_
  - _self_
name: none
profiles: [none]
