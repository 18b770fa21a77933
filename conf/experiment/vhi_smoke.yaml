# @package _global_
# The VHI pipeline in a few minutes on 2 cores: a tiny world with people, MobileNetV3 detector with its
# person head, the VHI head end to end for 2 steps, validation, test (every VHI metric) and checkpoints.
defaults:
  - vhi_cpu

data:
  num_workers: 0
  image_size: [212, 169]
  world: {num_images: 4, num_test_images: 3, resolution: [424, 339], seed: 0, people_fraction: 1.0}
  val_world: {num_images: 0, num_test_images: 2, resolution: [424, 339], seed: 1000, people_fraction: 1.0}
augment:
  edit: {p_edit: 1.0, p_human: 1.0}
model:
  model:
    backbone: mobilenet_v3
    min_size: 169
    max_size: 212
    rpn_pre_nms_top_n_train: 200
    rpn_post_nms_top_n_train: 100
    rpn_pre_nms_top_n_test: 100
    rpn_post_nms_top_n_test: 50
    box_batch_size_per_image: 64
    box_detections_per_img: 30
    keypoint_layers: [64, 64]
  vhi: {hidden: 64}
  warmup_iters: 2
  train_image_every_n_steps: 1
  val_images: 1
trainer:
  max_steps: 2
  max_epochs: 1
  limit_val_batches: 1
  limit_test_batches: 2
  log_every_n_steps: 1
callbacks:
  step_checkpoint: {every_n_train_steps: 1}
paper: null
