# Model error: the true m, I, b, r = nominal (Table 1) × mismatch factors; the observer,
# feedforward, learners and Riccati oracle all use the nominal values.
defaults:
  - /schema/plant@_here_
  - _self_
name: mismatch
mismatch:
  m: 1.2
  I: 0.8
  b: 1.1
  r: 0.9
