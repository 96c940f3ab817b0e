# What a run writes besides metrics.csv and summary.json.
defaults:
  - /schema/logging@_here_
  - _self_
mcap: true          # signals.mcap: every signal as ROS 2 (CDR) messages with their schemas, Foxglove-ready
decimation: 1       # log every n-th sample (1: the control rate 1/sim.dt)
timeseries: true    # timeseries.parquet
chunk: 2.0          # signals.mcap: simulated seconds per compressed chunk, each flushed when written
background: true    # signals.mcap: write chunk k on a worker thread while chunk k+1 is computed
fsync: false        # fsync every chunk too (power-loss safety; SIGKILL safety needs only the flush)
zstd_level: 1       # paper run 3.13 MB; 3: 5% smaller, -1: 6% larger (README, Benchmarks: what each level costs in time)
scene_period: 0.5   # /viz/scene: one update per this many simulated seconds
path_points: 500    # /viz/scene: at most this many points per drawn path
progress: 10.0      # seconds between progress lines of a run and of a sweep (0: none)
