# Table 1 with the input matrix B of Eq. (5) as printed (ERRATA: kept as the default plant).
defaults:
  - /schema/plant@_here_
  - _self_
name: paper
m: 4.5
I: 2.7
b: 0.1
r: 0.05
input_matrix: paper
