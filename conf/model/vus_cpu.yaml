# The CPU default (`make train`): the VUS network's heads (boxes car / car_uncommon, instance masks + the
# dynamic-part channel, the 12-item state vector) on one ResNet18-FPN trained from scratch with BatchNorm.
# Frozen backbones need trained weights, which cannot be downloaded here: with local weights use
# model=vus (the paper: two frozen ResNet50-FPN) or model=vus_light (two frozen ResNet18-FPN).
defaults:
  - vus_light
  - _self_
model:
  backbones: single_trainable
  trainable_layers: 5
  norm: bn
lr: 0.01
warmup_iters: 100
train_image_every_n_steps: 100
grad_clip_norm: 10.0
lr_milestones: [4]              # with trainer=cpu's 5 epochs: x0.1 for the last one
