# @package _global_
# Comparison table: our two-backbone multi-task network trained on 3D-rendered uncommon states of procedural cars.
defaults:
  - override /data: synthetic_rendering

model:
  model: {backbones: two_frozen, part_head: true, state_head: mask_branch}
optimized_metric: val/bbox_max_iou
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: comparison, row: "Our Network + Rendering Data"}
