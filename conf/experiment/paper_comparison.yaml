# @package _global_
# Question: on the paper's scenario (Table 1 plant, disturbance (36), circle, 20 s), how does
# every controller the project has compare on the indices (38)-(41) and on the cost (27)?
# `glob(*)` takes every option of conf/controller/, so a new controller joins the
# comparison without editing this file.  The seeds only change seeded elements (random
# disturbance, measurement noise, MLP initialisation): on this deterministic scenario the
# polynomial learner and the baselines give identical rows for every seed, which the table shows.
#   python -m wmr_exp -m +experiment=paper_comparison [hydra/launcher=joblib]
defaults:
  - override /disturbance: paper
  - override /trajectory: circle
  - override /plant: paper

sim:
  T: 20.0

hydra:
  sweep:
    dir: runs/sweeps/paper_comparison
  sweeper:
    params:
      controller: glob(*)
      seed: range(3)
