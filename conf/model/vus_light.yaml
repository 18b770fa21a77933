# CPU default: the VUS network's structure (two frozen backbones, concat fusion, every head) with
# ResNet18-FPN backbones and images kept at the synthetic world's size, fewer RPN proposals and RoIs.
defaults:
  - vus
  - _self_
model:
  backbone: resnet18
  min_size: 338
  max_size: 423
  rpn_pre_nms_top_n_train: 1000
  rpn_post_nms_top_n_train: 500
  rpn_pre_nms_top_n_test: 500
  rpn_post_nms_top_n_test: 300
  box_batch_size_per_image: 256
warmup_iters: 50
train_image_every_n_steps: 50
