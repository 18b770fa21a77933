# @package _global_
# Comparison table: our two-backbone multi-task network trained on on-the-fly 3D part-guided edits.
defaults:
  - override /augment: vus

model:
  model: {backbones: two_frozen, part_head: true, state_head: mask_branch}
optimized_metric: val/bbox_max_iou
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: comparison, row: "Our Network + Our Data"}
