# @package _global_
# Training-set size: 5K source images in the paper, times size_factor (default 0.01: 50 images).
size_factor: 0.01
data:
  world:
    num_images: ${scaled:5000,${size_factor}}
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: size, row: "5K"}
