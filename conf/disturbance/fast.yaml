# High-frequency sinusoid (fast.frequency Hz) that violates Assumption 1 (slowly varying d).
defaults:
  - /schema/disturbance@_here_
  - _self_
name: fast
profiles: [fast]
