# A real ApolloCar3D tree (or any tree in its format), edited on the fly. Part annotations per model come
# from `vusnet-parts annotate` (default <root>/parts). Set the root with data.root=... or APOLLOCAR3D_ROOT.
# Validation/test: the synthetic world's 3D-rendered uncommon states, unless data.val / data.test are
# pointed at VUS-format files (see data/vus.yaml).
defaults:
  - eval/synthetic@_here_
  - _self_
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
eval_batch_size: 2
num_workers: 2
persistent_workers: true  # workers keep their caches (car models, part annotations) across epochs
seed: ${seed}
root: ${oc.env:APOLLOCAR3D_ROOT,???}
parts_dir: ${data.root}/parts
image_size: [846, 677]
train:
  _target_: datamodules.augmented.AugmentedDataset
  _partial_: true
  seed: ${seed}
  edit: ${augment.edit}
  source:
    _target_: datamodules.augmented.ApolloSceneSource
    root: ${data.root}
    split: train
    parts_dir: ${data.parts_dir}
    size: [1692, 1355]  # edits are made at this size (null: as stored), then resized
    max_images: null
  transform:
    _target_: datamodules.transforms.TrainTransform
    size: ${data.image_size}
    flip_prob: 0.0
    # With this probability the edited sample is cut, before the resize, to 1/s of the image (s drawn in
    # zoom_range) around one car, an edited one when there is one: that car reaches the network at up to
    # s times the resolution (0: off; every sample is the whole image).
    zoom_prob: 0.0
    zoom_range: [1.0, 2.0]
