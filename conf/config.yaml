# wmr_exp: one run of the closed loop.  Choose an option per group, override any field:
#   python -m wmr_exp controller=actor_critic disturbance=paper sim.T=10 seed=3
defaults:
  - base_config
  - _self_

seed: 0
resume: false  # true: skip runs whose run directory is already complete (README, "Sweeps")

hydra:
  run:
    dir: runs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${controller.name}_${disturbance.name}_s${seed}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [hydra.launcher, hydra/launcher, resume, experiment]
  # End of a multirun: one table of every run (sweep_metrics.parquet/.csv), a count of failed
  # runs and a non-zero exit status if any failed; a progress line while it runs.
  callbacks:
    sweep:
      _target_: wmr_exp.sweep.SweepCallback
