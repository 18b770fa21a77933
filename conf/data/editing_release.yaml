# The authors' released edited images (COCO JSON with segmentation_part and 6-item states; categories
# 1 car / 2 car_uncommon). data.ann_file=<their train json> data.image_root=<their images>.
# Validation/test: the synthetic world's 3D-rendered uncommon states.
defaults:
  - eval/synthetic@_here_
  - _self_
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
eval_batch_size: 2
num_workers: 2
persistent_workers: true  # workers keep their caches (car models, part annotations) across epochs
seed: ${seed}
image_size: [846, 677]
ann_file: ???
image_root: null
train:
  _target_: datamodules.augmented.LabelledDataset
  _partial_: true
  dataset:
    _target_: datamodules.vus_coco.VUSCocoDataset
    ann_file: ${data.ann_file}
    image_root: ${data.image_root}
  size: ${data.image_size}
  flip_prob: 0.0
  seed: ${seed}
