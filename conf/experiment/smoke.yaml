# @package _global_
# A 2-step fit + evaluation on a tiny world: checks the whole pipeline in under 2 minutes on 2 cores.
defaults:
  - override /model: vus_light
  - override /trainer: cpu

data:
  num_workers: 0
  image_size: [212, 169]
  world: {num_images: 4, num_test_images: 3, resolution: [424, 339], seed: 0}
  val_world: {num_images: 0, num_test_images: 2, resolution: [424, 339], seed: 1000}
model:
  model: {min_size: 169, max_size: 212, rpn_pre_nms_top_n_train: 200, rpn_post_nms_top_n_train: 100, rpn_pre_nms_top_n_test: 100, rpn_post_nms_top_n_test: 50, box_batch_size_per_image: 64}
  warmup_iters: 2
  train_image_every_n_steps: 1
  val_images: 1
trainer:
  max_steps: 2
  max_epochs: 1
  limit_val_batches: 1
  limit_test_batches: 1
  log_every_n_steps: 1
callbacks:
  step_checkpoint: {every_n_train_steps: 1}
