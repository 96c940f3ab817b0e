# Table 1 with the differential-drive input matrix B = (1/r)[[cθ, cθ], [sθ, sθ], [b, -b]].
defaults:
  - base_plant
  - _self_
name: textbook
input_matrix: textbook
