# @package _global_
# debug=<name>: settings for finding a bug quickly. This file is the base of the others: one process, one
# epoch, no loggers, anomaly detection, DEBUG logging, outputs under outputs/debug/.
task_name: debug
tags: [debug]
extras:
  print_config: true
logger: null
data:
  num_workers: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 1
  detect_anomaly: true
hydra:
  run:
    dir: ${vusnet_outputs:}/debug/runs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: ${vusnet_outputs:}/debug/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
  job_logging:
    root:
      level: DEBUG
