# Gerono's lemniscate x = a sin(2πt/period), y = (a/2) sin(4πt/period) about q_d(0)'s position,
# started on its tangent (θ_d(0) = q_d0[2] + π/4: q_d0[2] rotates the figure); v_r(t), w_r(t) and their
# derivatives are analytic, and v_r ≥ (2πa/period)·√(7/16) > 0.
defaults:
  - /schema/trajectory@_here_
  - _self_
name: figure8
size: 2.0  # half-width a [m]
period: 40.0  # [s]
q_d0: [0.0, 0.0, 0.0]
