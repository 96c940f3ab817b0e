# The optimum the learners are measured against: same kinematic law, DO and feedforward, with
# the optimal term τ_o = −K e_η, K = R⁻¹gᵀP from the Riccati equation of the nominal model.
defaults:
  - /schema/lqr@_here_
  - _self_
name: lqr
