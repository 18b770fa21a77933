# @package _global_
# Overfit a few batches: the losses must go towards zero, else the model or the labels are wrong.
defaults:
  - default

trainer:
  max_epochs: 20
  overfit_batches: 3
  detect_anomaly: false
