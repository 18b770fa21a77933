# Baseline: a plain Mask R-CNN, one trainable ResNet50-FPN backbone, the same box classes
# (background / car / car_uncommon) and instance masks, without the part channel and the state head.
defaults:
  - vus
  - _self_
model:
  backbones: single_trainable
  part_head: false
  state_head: none
