# last.ckpt every `every_n_train_steps` steps (a killed run loses at most that many), a checkpoint per
# epoch of which the newest `epoch_checkpoint.save_top_k` are kept (-1: all, 0: none), and the best by the
# optimised metric as weights only (what eval, predict and weight initialisation need; half the size, not
# resumable). Disk: see "Disk budget" in the README.
step_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  every_n_train_steps: 50
  save_top_k: 0
  save_last: true
  # Always last.ckpt (written atomically): with the counter, a resumed run whose restored callback state
  # names another last.ckpt (a moved or copied run folder) wrote last-v1.ckpt beside the old one.
  enable_version_counter: false
epoch_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch{epoch:03d}"
  auto_insert_metric_name: false
  every_n_epochs: 1
  monitor: epoch          # "the newest N": ranked by epoch number
  mode: max
  save_top_k: 2
best_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "best"
  monitor: ${optimized_metric}
  mode: max
  save_top_k: 1
  save_weights_only: true
  enable_version_counter: false
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
