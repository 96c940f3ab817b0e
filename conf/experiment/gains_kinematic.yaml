# @package _global_
# Question: how sensitive is the learner's tracking to the kinematic gains c1, c2, c3 of (15)
# (paper: 2, 4, 5)?  A 3×3×3 grid around the paper's values, factor 2 each way.
#   python -m wmr_exp -m +experiment=gains_kinematic hydra/launcher=joblib
sim:
  T: 20.0

hydra:
  sweep:
    dir: runs/sweeps/gains_kinematic
  sweeper:
    params:
      controller: actor_critic
      controller.c1: 1.0,2.0,4.0
      controller.c2: 2.0,4.0,8.0
      controller.c3: 2.5,5.0,10.0
