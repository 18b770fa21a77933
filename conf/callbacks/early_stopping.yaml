# callbacks=early_stopping: the default callbacks plus early stopping on the optimised metric
# (callbacks.early_stopping.patience=5 ...).
defaults:
  - default
  - _self_

early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: ${optimized_metric}
  mode: max
  patience: 3
  min_delta: 0.0
  check_finite: true
