# @package _global_
# Stage 2: the auxiliary backbone learns general detection and instance segmentation on a COCO-format
# dataset (data.root=... or COCO_ROOT; its categories are mapped to 1..C, set model.model.num_classes to
# C + 1: 81 for COCO 2017). Start it from a torchvision checkpoint if you have one locally
# (model.model.weights=/path/maskrcnn_resnet50_fpn_coco.pth); its best.ckpt initialises experiment=vus.
defaults:
  - override /data: coco
  - override /augment: none

model:
  model:
    backbones: single_trainable
    trainable_layers: 5
    num_classes: 81
    keep_labels: null
    part_head: false
    state_head: none
optimized_metric: val/bbox_map
run_test: false
