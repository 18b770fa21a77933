# @package _global_
# Fast dev run: one training, one validation and one test batch, no checkpoints; finds crashes in seconds.
defaults:
  - default

trainer:
  fast_dev_run: true
