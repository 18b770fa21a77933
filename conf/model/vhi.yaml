# The VHI multi-stream network (vusnet.models.vhi.VHINet, the paper's Sec. "Multi-Stream Network for VHI
# Parsing") on the VUS network of the CPU default (model=vus_cpu) with its person head: people (category 3)
# and COCO-17 keypoints beside the car classes. Streams: human (RoIAlign -> convs), pose (34-d box-relative
# keypoints -> 2 x FC256), vehicle (RoIAlign + the multi-task branch features + the predicted state vector),
# spatial (HO-RCNN pattern + the warped dynamic-part mask); fused into one logit per interaction
# (augment.vocab.INTERACTION_LABELS), interactiveness and the part. Trained end to end here (the detector
# from scratch with its own losses); freeze_detector=true with model.model.weights=<VUS(+person)
# checkpoint> trains the VHI head alone (experiment=vhi).
defaults:
  - vus_cpu
  - _self_
_target_: vusnet.lit.vhi.VHILitModule
# SGD at vus_cpu's former rate: the VHI runs and head_lr_mult were measured with it.
optimizer: sgd
lr: 0.01
model:
  person_head: true
  mask_rois_per_image: 0          # every positive, as the VHI figures of the README were measured
  keypoint_layers: [256, 256, 256, 256]   # torchvision's keypoint R-CNN: eight of 512
  mixed_precision: "off"          # float32, as the VHI figures of the README were measured
pairs_from: detected            # gt | detected: boxes of the training pairs (evaluation reports both)
freeze_detector: false
vhi:
  max_people: 15                # pairs per image: every kept person x every kept vehicle
  max_vehicles: 15
  box_score_thresh: 0.05        # detections below are not paired
  neg_per_pos: 3                # negatives sampled per positive pair in training
  use_pose: true
  use_part_channel: true        # the spatial stream's dynamic-part channel
  use_vehicle_branch: true      # the vehicle stream's multi-task branch features and state vector
  hidden: 256
  fusion: concat                # concat (streams -> 2 FC layers -> heads) | late (a head per stream, logits summed)
  iou_thresh: 0.5               # a pair is positive when min(IoU_person, IoU_vehicle) >= 0.5
vhi_evaluator:
  iou_thresh: 0.5
predictions_score_thresh: 0.01  # vhi_predictions.json: detected pairs with a top score below are left out
