# @package _global_
# Ablation: VUS data + the VUS network.
defaults:
  - override /augment: vus
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: ablation, row: "VUS Data + VUS Network"}
