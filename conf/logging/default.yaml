# What a run writes besides metrics.csv and summary.json.
defaults:
  - base_logging
  - _self_
mcap: true
decimation: 1
timeseries: true
progress: 10.0  # seconds between progress lines (0: none)
