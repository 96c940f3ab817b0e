# A weaving path: constant v_r, heading θ_d(t) = θ_d(0) + w_r t + amplitude·sin(omega t)
# (w_r(t) = w_r + amplitude·omega·cos(omega t); w_r = 0 weaves about a straight line).
defaults:
  - /schema/trajectory@_here_
  - _self_
name: sinusoid
v_r: 0.5
w_r: 0.0
amplitude: 0.5  # heading amplitude [rad]
omega: 0.5  # heading frequency [rad/s]
q_d0: [0.0, 0.0, 0.0]
