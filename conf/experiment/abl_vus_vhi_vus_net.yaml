# @package _global_
# Ablation: VUS data + VHI data (people interacting with opened parts, augment=vus_vhi) + the VUS network.
defaults:
  - override /augment: vus_vhi
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: ablation, row: "VUS Data + VHI Data + VUS Network"}
