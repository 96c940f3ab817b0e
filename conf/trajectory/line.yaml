# A straight line at constant speed v_r from q_d(0) along its heading (generator (11), w_r = 0).
defaults:
  - /schema/trajectory@_here_
  - _self_
name: line
v_r: 0.5
w_r: 0.0
q_d0: [0.0, 0.0, 0.0]
