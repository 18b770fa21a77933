# kitti car instances (category car) for the main backbone's car-instance pre-training
# (experiment=pretrain_main data=kitti).
# KITTI labels only its training folder: the last 20% of it is held out for validation. Root: data.root=... or KITTI_ROOT.
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
eval_batch_size: 2
num_workers: 2
persistent_workers: true  # workers keep their caches (car models, part annotations) across epochs
seed: ${seed}
image_size: [1024, 512]
root: ${oc.env:KITTI_ROOT,???}
train:
  _target_: datamodules.augmented.instance_png_set
  _partial_: true
  kind: kitti
  root: ${data.root}
  split: training
  holdout: train
  size: ${data.image_size}
  flip_prob: 0.5
  seed: ${seed}
val:
  _target_: datamodules.augmented.instance_png_set
  _partial_: true
  kind: kitti
  root: ${data.root}
  split: training
  holdout: val
  size: ${data.image_size}
test: null
