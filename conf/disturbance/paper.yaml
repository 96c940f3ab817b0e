# Eq. (36): τ_d1 = 0.3 sin(t+0.5) sin(0.2t), τ_d2 = 0.2 cos(t+0.4) sin(0.2t)
defaults:
  - /schema/disturbance@_here_
  - _self_
name: paper
profiles: [paper]
