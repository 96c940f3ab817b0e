# The paper's controller exactly as printed (errata fixed): kinematic law (15), DO (18),
# feedforward (24), polynomial actor-critic (32)-(35) with Table 3 gains and probing (37).
defaults:
  - /schema/actor_critic@_here_
  - _self_
name: actor_critic
c1: 2.0
c2: 4.0
c3: 5.0
xi: [10.0, 10.0]
Q: [[5.0, 0.0], [0.0, 5.0]]
R: [[1.0, 0.0], [0.0, 1.0]]
kc: 10.0
ka1: 50.0
ka2: 20.0
sigma: 0.005
kappa: 2000.0
Wc0: [10.0, 1.0, 20.0]
Wa0: [0.0, 0.0, 0.0]
exploration: true
t_explore: 2.0
