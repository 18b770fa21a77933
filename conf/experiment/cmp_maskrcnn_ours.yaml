# @package _global_
# Comparison table: Mask R-CNN (one trainable backbone, no part/state heads) trained on on-the-fly 3D part-guided edits.
defaults:
  - override /augment: vus

model:
  model: {backbones: single_trainable, part_head: false, state_head: none}
optimized_metric: val/bbox_max_iou
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: comparison, row: "Mask-RCNN + Our Data"}
