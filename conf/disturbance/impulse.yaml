# A short rectangular pulse impulse.amplitude [N m] at impulse.t_on lasting impulse.width [s].
defaults:
  - base_disturbance
  - _self_
name: impulse
profiles: [impulse]
