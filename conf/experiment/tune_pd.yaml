# @package _global_
# Question: what PD gains are best for the cost the paper's learner minimises, so that the PD
# baseline is a fair one?  Optuna (TPE, seeded) minimises J = ∫₀ᵀ (e_ηᵀ Q e_η + τ_oᵀ R τ_o) dt,
# the integral of the `cost_rate` signal ((27) along the run, Q = 5I, R = I), on the paper's
# scenario over K_p (per channel, log scale) and K_d (per channel).  A diverged trial scores +inf.
#   python -m wmr_exp -m +experiment=tune_pd                 # 150 trials, T = 20 s (~4 min)
#   python -m wmr_exp.tuned runs/sweeps/tune_pd              # writes conf/controller/pd_tuned.yaml
defaults:
  - override /controller: pd
  - override /disturbance: paper
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe

sim:
  T: 20.0

# The sampler sets these scalars; the list-valued gains are built from them.  Their values
# here are conf/controller/pd.yaml's, so the preset alone composes the default PD.
vars:
  kp_v: 5.0
  kp_w: 5.0
  kd_v: 0.1
  kd_w: 0.1
controller:
  kp: ["${vars.kp_v}", "${vars.kp_w}"]
  kd: ["${vars.kd_v}", "${vars.kd_w}"]

hydra:
  sweep:
    dir: runs/sweeps/tune_pd
  sweeper:
    direction: minimize
    study_name: tune_pd
    storage: null  # in memory (optuna 2.10's database storage does not support SQLAlchemy 2)
    n_trials: 150
    n_jobs: 1  # trials per batch: set it to the launcher's worker count (e.g. 2 with joblib)
    max_failure_rate: 0.0  # a failed (raising) trial is a bug, not a bad point: stop
    sampler:
      seed: 0
      n_startup_trials: 15
    params:
      vars.kp_v: tag(log, interval(0.3, 100.0))
      vars.kp_w: tag(log, interval(0.3, 100.0))
      vars.kd_v: interval(0.0, 2.0)
      vars.kd_w: interval(0.0, 2.0)
