# @package _global_
# The VHI network trained end to end on the CPU (10-13 minutes on 2 cores): VUS + VHI edits of the
# built-in world (augment=vus_vhi, people at every edited car with an opened door, trunk or bonnet,
# bystanders), the detector (the CPU default's ResNet18-FPN from scratch with its person head) and the
# multi-stream VHI head together; validation and test on worlds with people (data=synthetic_vhi). Test
# metrics: vhi_* on pairs of detected boxes, vhi_gt_* on pairs of the GT boxes (pairs_from=gt),
# person_bbox_map, kp_map and the VUS metrics.
defaults:
  - override /data: synthetic_vhi
  - override /augment: vus_vhi
  - override /model: vhi

augment:
  # More interacting people per step than vus_vhi's defaults: every edit opens a part (p_movable 1) and
  # gets people (p_human 1), so ~1.4 GT interactions per training image instead of ~0.8.
  edit: {p_edit: 0.8, p_movable: 1.0, p_human: 1.0, max_humans: 3}
data:
  world: {num_images: 100, num_test_images: 30, people_fraction: 1.0, max_people: 3}
  val_world: {num_test_images: 30, people_fraction: 1.0, max_people: 3}
model:
  warmup_iters: 20              # vus_cpu's 100 would cover most of the ~135 steps of this run
  pairs_from: gt                # the detector trained from scratch here finds no person in 135 steps
  head_lr_mult: 2               # the VHI head's SGD group at 2 x lr, with its own gradient clip
  vhi:
    fusion: late                # a head per stream: the from-scratch detector's RoI features do not
                                # drown the spatial and pose streams (README, "VHI network")
  model:
    box_batch_size_per_image: 64          # RoIs per image of the box, mask, keypoint and multi-task heads
    keypoint_layers: [128, 128, 128, 128]
    box_detections_per_img: 50            # the kept detections paired and scored at evaluation
trainer:
  max_epochs: 3
optimized_metric: val/vhi_gt_det_map
# Where this run sits in the paper's tables (vusnet-compare): the VHI comparison (tab. "VUSforVHI").
paper: {table: vhi, row: "Ours"}
