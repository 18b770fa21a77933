# @package _global_
# Comparison table: Mask R-CNN (one trainable backbone, no part/state heads) trained on sources without edits (only common states).
defaults:
  - override /augment: none

model:
  model: {backbones: single_trainable, part_head: false, state_head: none}
optimized_metric: val/bbox_max_iou
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: comparison, row: "Mask-RCNN + Existing Data"}
