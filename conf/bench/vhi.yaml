# vusnet-bench vhi: one VHI person at half resolution, by stage (pose + IK, texture, raster, shade, shadow, labels).
name: vhi
repeat: 10
seed: 0
preview: ""  # a PNG of the rendered people
out: ""
