# @package _global_
# Ablation: VUS data + Mask R-CNN (no part / state heads).
model:
  model: {backbones: single_trainable, part_head: false, state_head: none}
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: ablation, row: "VUS Data"}
