# Table 1 integrated as the full Euler-Lagrange model (4)-(5) in (x, y, θ) with the constraint
# force λ = −m(ẏ sθ + ẋ cθ)θ̇; signal constraint_drift = ẋ sθ − ẏ cθ reports how well (2) holds.
defaults:
  - /schema/plant@_here_
  - _self_
name: lagrangian
model: lagrangian
