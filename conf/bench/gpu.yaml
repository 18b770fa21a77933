# vusnet-bench gpu: training throughput of the VUS network on a GPU with the on-the-fly augmentation.
name: gpu
steps: 300
warmup: 20
workers: 8
batch_size: 2
size: 1333x1068
augment: vus
root: ""
images: 32
cars: 10
backbone: resnet50
weights: ""
precision: bf16-mixed
time_limit_s: 300.0
device: cuda
seed: 0
out: ""
