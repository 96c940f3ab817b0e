# @package _global_
# Question: what does each part of the hierarchical controller contribute on the paper's
# scenario?  One part removed at a time (conf/ablation/): the disturbance observer (18), the
# feedforward (24), the probing signal (37), the learner (frozen at Ŵc(0), Ŵa(0)), against the
# full controller.  Add a learning controller to `controller` to ablate it too.
#   python -m wmr_exp -m +experiment=ablation
defaults:
  - override /disturbance: paper

sim:
  T: 20.0

hydra:
  sweep:
    dir: runs/sweeps/ablation
  sweeper:
    params:
      controller: actor_critic
      +ablation: glob(*)
