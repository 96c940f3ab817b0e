# High-frequency sinusoid (fast.frequency Hz) that violates Assumption 1 (slowly varying d).
defaults:
  - base_disturbance
  - _self_
name: fast
profiles: [fast]
