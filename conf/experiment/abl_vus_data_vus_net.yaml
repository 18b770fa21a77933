# @package _global_
# Ablation: VUS data + the VUS network.
defaults:
  - override /augment: vus
