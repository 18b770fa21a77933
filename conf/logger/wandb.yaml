# Weights & Biases, offline: runs are written to <run>/wandb and uploaded later with `wandb sync`
# (needs the `wandb` extra: pip install 'vusnet[wandb]'). logger.wandb.offline=false logs online.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  save_dir: ${paths.output_dir}
  offline: true
  project: vusnet
  name: null
  id: null
  tags: ${tags}
  log_model: false
  prefix: ""
  group: ""
  job_type: ""
