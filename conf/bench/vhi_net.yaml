# vusnet-bench vhi_net: cost of the VHI head at 15 people x 15 vehicles (225 pairs) against the detector's
# forward pass on the same image (inference, one image).
name: vhi_net
backbone: resnet50
backbones: two_frozen
width: 846                 # 1/4 of ApolloCar3D's width; the height keeps its aspect ratio
people: 15
vehicles: 15
hidden: 256
keypoint_layers: 8x512     # torchvision's keypoint head
repeat: 3
warmup: 1
threads: 0                 # torch threads (0: torch's default)
device: cpu
out: ""
