# The paper's VUS network: two frozen ResNet50-FPN backbones (main: car features, auxiliary: general
# features) fused by per-level concatenation (512 channels, the authors' release), heads for boxes
# (background / car / car_uncommon), instance masks + the dynamic-part channel, and the 12-item state
# vector regressed from the mask branch. SGD as in the paper: lr 0.002, momentum 0.9, wd 1e-4, x0.1 every
# 5 epochs, linear warm-up (1000 iterations in the release).
_target_: vusnet.lit.VUSLitModule
_recursive_: false  # the LitModule builds model/evaluator itself and stores their config in checkpoints
model:
  _target_: vusnet.models.VUSMaskRCNN
  backbone: resnet50
  aux_backbone: null            # same as backbone
  backbones: two_frozen         # two_frozen | single_frozen | single_trainable
  fusion: concat                # concat (512 ch) | concat_reduce (1x1 conv to 256) | sum
  trainable_layers: 3           # single_trainable only
  norm: frozen_bn               # frozen_bn | bn
  num_classes: 3
  keep_labels: [1, 2]           # person (3) instances are not learnt by this network
  part_head: true
  state_head: mask_branch       # mask_branch (the paper) | box_branch (the release) | none
  state_on: all                 # all positive RoIs | uncommon ones
  part_pos_weight: 10.0         # the release; 1.0 = the paper's plain per-pixel mean
  # Training of the multi-task branch (1 / 0: the paper): extra RoIs per uncommon-state GT car (its box
  # and uncommon_rois - 1 copies with sides jittered by up to roi_jitter), factors of L_part and L_state,
  # and the weight of the set items in L_state.
  uncommon_rois: 0
  roi_jitter: 0.1
  # Positive RoIs per image that train the multi-task branch at most, the GT cars taking turns (0: every
  # positive of the box sample, the paper).
  mask_rois_per_image: 0
  part_loss_weight: 1.0
  state_loss_weight: 1.0
  state_pos_weight: 1.0
  # The part mask and the state vector from a small CNN of their own on each RoI's crop of the input
  # image (the box grown by crop_context, resampled to crop_size pixels), not from the FPN features of
  # the mask branch (false: the paper). state_head: none still turns the state vector off.
  crop_head: false
  crop_width: 16
  crop_size: 64
  crop_context: 0.1
  crop_rois: 0                  # extra jittered RoIs of each uncommon car for the crop head only
  crop_memory: 0                # its last N crops of uncommon cars, kept (0: none) ...
  crop_memory_batch: 64         # ... of which this many train it again each step
  min_size: 800
  max_size: 1333
  # off | bf16 | auto: the backbone, the RPN's conv and the RoI heads in bfloat16 (auto: where the device
  # computes it natively), anchors, boxes and losses in float32 (vusnet.models.precision).
  mixed_precision: "off"
  box_score_thresh: 0.05
  box_detections_per_img: 100
  # Local files only (nothing is downloaded): a torchvision detection state dict or a Lightning
  # checkpoint of a pre-training stage. Without any the network is random (a warning says so).
  weights: null
  main_weights: null
  aux_weights: null
  aux_source: aux               # main: read the aux backbone from a single-backbone checkpoint
optimizer: sgd                  # sgd (the paper) | adamw (momentum unused)
lr: 0.002
momentum: 0.9
weight_decay: 1.0e-4
lr_step_epochs: 5
lr_gamma: 0.1
lr_milestones: null             # e.g. [8, 11] for the release's 13-epoch schedule
warmup_iters: 1000
warmup_factor: 0.001
evaluator:
  _target_: vusnet.metrics.VUSEvaluator
  backend: pycocotools          # pycocotools | faster_coco_eval (agree to 1e-4)
  mask_thresh: 0.5
  score_thresh: 0.5             # max-IoU and state matching only; mAP ranks every detection
  match_iou: 0.5
  state_thresh: 0.5
# Validation and test also run the part and state heads and the box classifier on the ground-truth boxes
# (gtbox_*: part IoU against the whole-car reference, state AUC, car_uncommon-against-car AUC): whether those
# heads learn, whatever the detector finds.
gt_box_heads: true
train_images: 2
train_image_every_n_steps: 100
val_images: 4
vis_score_thresh: 0.5
