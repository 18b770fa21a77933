# VUS-format COCO files for every split (DESIGN.md): e.g. a VUS benchmark you annotated, or a
# pre-generated augmented set. Paths: data.train_file=..., data.val_file=..., data.test_file=...
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
eval_batch_size: 2
num_workers: 2
persistent_workers: true  # workers keep their caches (car models, part annotations) across epochs
seed: ${seed}
image_size: [846, 677]
train_file: ???
val_file: ???
test_file: ${data.val_file}
train:
  _target_: datamodules.augmented.LabelledDataset
  _partial_: true
  dataset:
    _target_: datamodules.vus_coco.VUSCocoDataset
    ann_file: ${data.train_file}
  size: ${data.image_size}
  flip_prob: 0.0
  seed: ${seed}
val:
  _target_: datamodules.augmented.vus_coco_set
  _partial_: true
  ann_file: ${data.val_file}
  size: ${data.image_size}
test:
  _target_: datamodules.augmented.vus_coco_set
  _partial_: true
  ann_file: ${data.test_file}
  size: ${data.image_size}
