# A general COCO instance-segmentation dataset (the auxiliary backbone's pre-training,
# experiment=pretrain_aux). Categories are mapped to 1..C; set model.num_classes to C + 1.
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
eval_batch_size: 2
num_workers: 2
persistent_workers: true  # workers keep their caches (car models, part annotations) across epochs
seed: ${seed}
image_size: [846, 677]
root: ${oc.env:COCO_ROOT,???}
train:
  _target_: datamodules.augmented.coco_set
  _partial_: true
  ann_file: ${data.root}/annotations/instances_train2017.json
  image_root: ${data.root}/train2017
  size: ${data.image_size}
  flip_prob: 0.5
  seed: ${seed}
val:
  _target_: datamodules.augmented.coco_set
  _partial_: true
  ann_file: ${data.root}/annotations/instances_val2017.json
  image_root: ${data.root}/val2017
  size: ${data.image_size}
test: null
