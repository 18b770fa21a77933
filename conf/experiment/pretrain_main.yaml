# @package _global_
# Stage 1 of the paper's training: the main backbone learns car instance segmentation on
# ApolloCar3D-format data without edits (every car is a common car). Its best.ckpt initialises
# experiment=vus (model.model.main_weights=...). On a real tree: data=apollocar3d data.root=...
defaults:
  - override /augment: none

model:
  model: {backbones: single_trainable, trainable_layers: 5, part_head: false, state_head: none}
optimized_metric: val/segm_map
