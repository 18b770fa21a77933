# @package _global_
# Network-structure table: backbones=single_frozen, every head on, trained on our data.
model:
  model: {backbones: single_frozen}
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: structure, row: "S. B. Frozen"}
