# @package _global_
# Baseline of the VHI comparison: the same VHI network and data on a Faster-RCNN-style detector, without
# the VUS network's cues: no dynamic-part channel in the spatial stream, no multi-task branch features and
# no state vector in the vehicle stream (the detector has no part or state head).
defaults:
  - vhi_cpu

model:
  model: {part_head: false, state_head: none}
  vhi: {use_part_channel: false, use_vehicle_branch: false}
paper: {table: vhi, row: "Faster-RCNN"}
