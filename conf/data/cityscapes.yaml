# cityscapes car instances (category car) for the main backbone's car-instance pre-training
# (experiment=pretrain_main data=cityscapes). Root: data.root=... or CITYSCAPES_ROOT.
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
eval_batch_size: 2
num_workers: 2
persistent_workers: true  # workers keep their caches (car models, part annotations) across epochs
seed: ${seed}
image_size: [1024, 512]
root: ${oc.env:CITYSCAPES_ROOT,???}
train:
  _target_: datamodules.augmented.instance_png_set
  _partial_: true
  kind: cityscapes
  root: ${data.root}
  split: train
  size: ${data.image_size}
  flip_prob: 0.5
  seed: ${seed}
val:
  _target_: datamodules.augmented.instance_png_set
  _partial_: true
  kind: cityscapes
  root: ${data.root}
  split: val
  size: ${data.image_size}
test: null
