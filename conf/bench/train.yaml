# vusnet-bench train: train step of two frozen backbones vs one trainable (same batch, paired steps), and
# the augmentation time per image.
name: train
backbone: resnet50
width: 512
batch: 2
steps: 5
warmup: 1
augment: true
augment_files: 4
device: cpu
out: ""
