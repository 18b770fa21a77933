# @package _global_
# The smallest run through every stage (world build, edited training batches over 2 epochs, validation,
# test, checkpoints, TensorBoard): the sweep / resume / DDP tests use it. Smoke's pipeline with MobileNetV3
# backbones and 160x128 images.
defaults:
  - smoke

data:
  image_size: [160, 128]
  world: {num_images: 4, num_test_images: 2, resolution: [320, 256], seed: 0}
  val_world: {num_images: 0, num_test_images: 1, resolution: [320, 256], seed: 1000}
model:
  model: {backbone: mobilenet_v3, min_size: 128, max_size: 160}
trainer:
  max_steps: 4
  max_epochs: 2
