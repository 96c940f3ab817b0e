# `pd` with gains tuned for the cost (27), J = ∫ (e_ηᵀ Q e_η + τ_oᵀ R τ_o) dt over the
# run (signal cost_rate), on plant=paper, disturbance=paper,
# trajectory=circle, T = 20 s, mode continuous, seed 0.
# Obtained by `python -m wmr_exp -m +experiment=tune_pd` (150 trials, sampler seed 0)
# and `python -m wmr_exp.tuned runs/sweeps/tune_pd` from run 136_vars.kd_v=0.9772853415888216,vars.kd_w=1.1104870429370854,vars.kp_v=13.883643287186953,vars.kp_w=0.7972421656105292
# on 2026-12-12, code revision ac49568d7c06 (dirty).
# J = 15.9125 (untuned `pd`: J = 129.086).
defaults:
  - pd
  - _self_

name: pd_tuned
kp: [13.883643287186953, 0.7972421656105292]
kd: [0.9772853415888216, 1.1104870429370854]
