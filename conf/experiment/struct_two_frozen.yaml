# @package _global_
# Network-structure table: backbones=two_frozen, every head on, trained on our data.
model:
  model: {backbones: two_frozen}
