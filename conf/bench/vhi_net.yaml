# vusnet-bench vhi_net: the VHI head at people x vehicles pairs against the detector's forward on the same
# image (random weights, timing only).
name: vhi_net
backbone: resnet50
backbones: two_frozen
width: 846
people: 15
vehicles: 15
hidden: 256
keypoint_layers: 8x512
repeat: 3
warmup: 1
threads: 0
device: cpu
out: ""
