# Metrics as CSV in <run>/csv/metrics.csv (no extra needed).
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  version: ""
