# @package _global_
# Network-structure table: backbones=single_frozen, every head on, trained on our data.
model:
  model: {backbones: single_frozen}
