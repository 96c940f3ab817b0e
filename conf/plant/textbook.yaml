# Table 1 with the differential-drive input matrix B = (1/r)[[cθ, cθ], [sθ, sθ], [b, -b]].
defaults:
  - /schema/plant@_here_
  - _self_
name: textbook
input_matrix: textbook
