# The built-in synthetic ApolloCar3D-format world (built once into outputs/cache/synth, keyed by its
# settings): training sources are its closed-state images, edited on the fly (augment=...).
defaults:
  - eval/synthetic@_here_
  - _self_
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
eval_batch_size: 2
# Augmentation in the training process: on 2 CPU cores DataLoader workers compete with the training step's
# threads and slow it down several times. On a GPU machine raise it (data.num_workers=8).
num_workers: 0
persistent_workers: true  # workers keep their caches (car models, part annotations) across epochs
seed: ${seed}
# The world is rendered at 1/4 of ApolloCar3D's 3384 x 2710 (846 x 677) and edited at that size; the CPU
# default trains and evaluates at half of it. The paper's scale: data.image_size=[846,677] (or larger).
image_size: [424, 339]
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
    # With this probability the edited sample is cut, before the resize, to 1/s of the image (s drawn in
    # zoom_range) around one car, an edited one when there is one: that car reaches the network at up to
    # s times the resolution (0: off; every sample is the whole image).
    zoom_prob: 0.0
    zoom_range: [1.0, 2.0]
