# The built-in synthetic ApolloCar3D-format world (built once into outputs/cache/synth, keyed by its
# settings): training sources are its closed-state images, edited on the fly (augment=...).
defaults:
  - eval/synthetic@_here_
  - _self_
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
eval_batch_size: 2
num_workers: 2
seed: ${seed}
image_size: [423, 338]
train:
  _target_: datamodules.augmented.AugmentedDataset
  _partial_: true
  seed: ${seed}
  edit: ${augment.edit}
  source:
    _target_: datamodules.augmented.SyntheticSceneSource
    world: ${data.world}
    split: train
    size: null  # edits are made at this size (null: as stored), then resized
    max_images: null
    cache_root: ${paths.cache_dir}/synth
  transform:
    _target_: datamodules.transforms.TrainTransform
    size: ${data.image_size}
    flip_prob: 0.0
