# PD baseline (not specified in the paper; ERRATA "gaps").  Same kinematic loop (15); in the
# dynamic loop a PD law on the velocity error e_η = η − η_d,
#     τ = −g⁻¹ (K_p e_η + K_d ė_η),   ė_η from a first-order filter with time constant t_filter,
# with gains in velocity-loop units (1/s and dimensionless) mapped to wheel torques through the
# nominal input gain g = M̄⁻¹B̄.  No observer, no feedforward (flags turn them on).
# Gains: K_p = 5 1/s, K_d = 0.1 put the nominal velocity loop's rate at K_p/(1+K_d) ≈ 4.5 1/s in
# both channels: between the two channel rates of the LQR optimum for Q = 5I, R = I (7.0 and
# 0.59 1/s on the paper plant) and above the kinematic gain c1 = 2, so the inner loop is faster
# than the outer one.  `+experiment=tune_pd` tunes them for the learner's cost (27).
defaults:
  - /schema/pd@_here_
  - _self_
name: pd
kp: [5.0, 5.0]
kd: [0.1, 0.1]
t_filter: 0.01
