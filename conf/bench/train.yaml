# vusnet-bench train: train step of two frozen backbones vs one trainable (same batch, paired steps), and
# the augmentation time per image. mixed_precision=bf16|auto instead times one model config's network
# (model=, vus_cpu when empty) in float32 against that mode (vusnet.bench.train).
name: train
backbone: resnet50
width: 512
batch: 2
steps: 5
warmup: 1
augment: true
augment_files: 4
device: cpu
mixed_precision: ""
model: ""
out: ""
