# @package _global_
# Network-structure table: backbones=two_frozen, every head on, trained on our data.
model:
  model: {backbones: two_frozen}
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: structure, row: "T. B. Frozen"}
