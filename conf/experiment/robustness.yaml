# @package _global_
# Question: how does each controller hold up under every disturbance profile the project has
# (none, paper, step, bias, random, impulse, fast, sum), including ones that violate the
# slowly-varying assumption (fast, impulse)?  Seeds matter for the random profile (and any
# seeded controller); both globs pick up new options without editing this file.
#   python -m wmr_exp -m +experiment=robustness hydra/launcher=joblib
sim:
  T: 20.0

hydra:
  sweep:
    dir: runs/sweeps/robustness
  sweeper:
    params:
      controller: glob(*)
      disturbance: glob(*)
      seed: range(3)
