# The optimum the learners are measured against: same kinematic law, DO and feedforward, with
# the optimal term τ_o = −K e_η, K = R⁻¹gᵀP from the Riccati equation of the nominal model.
defaults:
  - base_lqr
  - _self_
name: lqr
