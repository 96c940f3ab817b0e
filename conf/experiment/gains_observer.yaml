# @package _global_
# Question: how sensitive is tracking to the observer gain Ξ = ξ I (paper: ξ = 10), for the
# learner and for the LQR optimum, under a slow (paper), a switching (step) and a fast
# disturbance?  A faster observer rejects more of d but passes more of the fast part through.
#   python -m wmr_exp -m +experiment=gains_observer
sim:
  T: 20.0

vars:
  xi: 10.0
controller:
  xi: ["${vars.xi}", "${vars.xi}"]

hydra:
  sweep:
    dir: runs/sweeps/gains_observer
  sweeper:
    params:
      controller: actor_critic,lqr
      disturbance: paper,step,fast
      vars.xi: 1.0,3.0,10.0,30.0,100.0
