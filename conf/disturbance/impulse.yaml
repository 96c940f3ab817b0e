# A short rectangular pulse impulse.amplitude [N m] at impulse.t_on lasting impulse.width [s].
defaults:
  - /schema/disturbance@_here_
  - _self_
name: impulse
profiles: [impulse]
