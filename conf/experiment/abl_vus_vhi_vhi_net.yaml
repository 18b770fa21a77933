# @package _global_
# Ablation: VUS data + VHI data + the VUS network + the VHI network (the last row of the paper's ablation:
# VUS parsing metrics of the detector and VHI detection / description of the multi-stream head).
defaults:
  - vhi_cpu
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: ablation, row: "VUS Data + VHI Data + VUS Network + VHI Network"}
