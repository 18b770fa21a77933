# @package _global_
# Stage 1 of experiment=vhi: the VUS network with its person head (people and COCO keypoints beside the
# car classes) trained on VUS + VHI edits, validated and tested on worlds with people. Its checkpoint is
# the frozen detector of experiment=vhi (model.model.weights=RUN/checkpoints/best.ckpt).
defaults:
  - vhi_cpu
  - override /model: vus_cpu

model:
  optimizer: sgd                # as the VHI figures of the README were measured (vus_cpu now uses AdamW)
  lr: 0.01
  model:
    person_head: true
    mask_rois_per_image: 0      # every positive, as for those figures (vus_cpu caps it at 16)
    keypoint_layers: [256, 256, 256, 256]
    mixed_precision: "off"      # float32, as for those figures (vus_cpu computes in bfloat16 where it can)
optimized_metric: val/segm_map
paper: null
