# Validation and test on the built-in synthetic world's 3D-rendered uncommon states (VUS format):
# validation on a separate world, test on the training world's own test split.
world:
  num_images: 200
  num_test_images: 50
  resolution: [846, 677]
  seed: 0
val_world:
  num_images: 0
  num_test_images: 24
  resolution: ${data.world.resolution}
  seed: 1000
val:
  _target_: datamodules.augmented.synthetic_test_set
  _partial_: true
  world: ${data.val_world}
  size: ${data.image_size}
  cache_root: ${paths.cache_dir}/synth
test:
  _target_: datamodules.augmented.synthetic_test_set
  _partial_: true
  world: ${data.world}
  size: ${data.image_size}
  cache_root: ${paths.cache_dir}/synth
