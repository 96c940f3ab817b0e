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
        exclude_keys: [hydra.launcher, hydra/launcher, resume, logging.progress, experiment]
  help:  # python -m wmr_exp --help
    app_name: wmr_exp
    header: |-
      == wmr_exp: robust optimal trajectory tracking of a wheeled mobile robot ==
        python -m wmr_exp [group=option ...] [key=value ...]   one run (a run directory under runs/)
        python -m wmr_exp -m key=a,b [hydra/launcher=batch]    a sweep (launchers: batch, joblib,
                                                               submitit_local, submitit_slurm,
                                                               slurm_cpu: an example SLURM setup)
        python -m wmr_exp -m +experiment=NAME                  a preset sweep (group experiment)
        python -m wmr_exp.report DIR ...                       figures and tables from runs and sweeps
        python -m wmr_exp.aot [--check]                        compile the engine ahead of time (the
                                                               first run does it if need be)
    footer: |-
      Group schema holds the typed schemas the options build on; it is not a choice.  README.md
      describes every group and key.  Powered by Hydra (https://hydra.cc); --hydra-help shows Hydra's flags.
    template: |-
      ${hydra.help.header}

      == Configuration groups (group=option) ==
      $APP_CONFIG_GROUPS
      hydra/launcher: basic (the default), batch, joblib, slurm_cpu, submitit_local, submitit_slurm

      == Config (override any key: key=value) ==
      $CONFIG
      ${hydra.help.footer}
  # End of a multirun: one table of every run (sweep_metrics.parquet/.csv), a count of failed
  # runs and a non-zero exit status if any failed; a progress line while it runs.
  callbacks:
    sweep:
      _target_: wmr_exp.sweep.SweepCallback
