# @package _global_
# Question: how do the weights of the cost (27), Q = q I and R = r I (paper: q = 5, r = 1),
# trade tracking accuracy against control effort, for the learner and for the LQR optimum of
# the same cost?  (The J column is in each run's own Q, R: compare it within a row of q, r;
# the indices (38)-(41) compare across.)
#   python -m wmr_exp -m +experiment=gains_cost
sim:
  T: 20.0

vars:
  q: 5.0
  r: 1.0
controller:
  Q: [["${vars.q}", 0.0], [0.0, "${vars.q}"]]
  R: [["${vars.r}", 0.0], [0.0, "${vars.r}"]]

hydra:
  sweep:
    dir: runs/sweeps/gains_cost
  sweeper:
    params:
      controller: actor_critic,lqr
      vars.q: 1.0,5.0,25.0
      vars.r: 0.2,1.0,5.0
