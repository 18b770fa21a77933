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
  min_size: 339                 # the CPU default's 424 x 339 images, not resized again
  max_size: 424
  box_batch_size_per_image: 128
  # Once the RPN finds the cars, the box sample's up to 32 positives per image (several per car) made the
  # mask branch the largest cost of a step: 16 per image, every car keeping one, is 1.28x faster per step
  # of a trained network and ~1.2x per run, its test mAP no lower over two seeds (README, "runs").
  mask_rois_per_image: 16
  # bfloat16 convolutions where the CPU has AVX512-BF16 or AMX, float32 elsewhere: 1.6x faster per
  # training step of this model on the reference machine (README, "bfloat16 on the CPU").
  mixed_precision: auto
  # COCO mAP ranks every detection: keep low-scoring ones (up to box_detections_per_img per image).
  box_score_thresh: 0.001
# AdamW: from random weights in 270 steps it learns boxes and masks faster than SGD (lr 0.01): test bbox /
# segm mAP 0.117 / 0.112 and 0.104 / 0.096 (seeds 0, 1) against 0.086 / 0.068 and 0.077 / 0.061 (README).
optimizer: adamw
lr: 5.0e-4
warmup_iters: 100
grad_clip_norm: 10.0            # a backbone trained from scratch needs it
lr_milestones: [2]              # with trainer=cpu's 3 epochs: x0.1 for the last one
train_image_every_n_steps: 100
