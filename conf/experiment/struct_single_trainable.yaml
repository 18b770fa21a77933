# @package _global_
# Network-structure table: backbones=single_trainable, every head on, trained on our data.
model:
  model: {backbones: single_trainable}
