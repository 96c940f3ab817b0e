# Example SLURM launcher (hydra/launcher=slurm_cpu): the submitit SLURM launcher with settings
# for CPU runs of this pipeline.  Adapt partition, account and limits to your cluster; any
# field can also be set on the command line (hydra.launcher.partition=...).
#   python -m wmr_exp -m +experiment=robustness hydra/launcher=slurm_cpu
defaults:
  - submitit_slurm

name: wmr_exp           # sbatch --job-name, what squeue shows (Hydra's job name would be 'app')
partition: cpu          # sbatch --partition
account: null           # sbatch --account, if your cluster charges one
timeout_min: 30         # per array task (one run, or jobs_per_task runs); a 20 s run takes seconds
cpus_per_task: 1        # the engine is single-threaded
mem_gb: 2
array_parallelism: 64   # at most this many jobs of the sweep's array run at once
jobs_per_task: 1        # consecutive jobs an array task runs as one batch (README: "Many short runs")
# Runs in the job's environment before the run, e.g. activate the project's environment:
setup:
  - "source ~/venvs/wmr_exp/bin/activate"
