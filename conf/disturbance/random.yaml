# Band-limited random torque, reproducible for a seed: a seeded sum of random.n_modes sinusoids below random.cutoff Hz, RMS random.amplitude.
defaults:
  - /schema/disturbance@_here_
  - _self_
name: random
profiles: [random]
