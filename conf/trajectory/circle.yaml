# The paper's reference: generator (11) with constant v_r, w_r (a circle of radius v_r/w_r).
defaults:
  - /schema/trajectory@_here_
  - _self_
name: circle
v_r: 0.5
w_r: 0.4
q_d0: [0.0, 0.0, 0.0]
