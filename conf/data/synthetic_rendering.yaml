# "Rendering data" (the paper's baseline): train on 3D-rendered uncommon states of procedural cars
# instead of edits of real sources: a third synthetic world (its own seed) whose VUS-format split of
# truly opened parts is the training set. Validation/test as data=synthetic.
defaults:
  - eval/synthetic@_here_
  - _self_
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
eval_batch_size: 2
num_workers: 2
persistent_workers: true  # workers keep their caches (car models, part annotations) across epochs
seed: ${seed}
image_size: [423, 338]
render_world:
  num_images: 0
  num_test_images: ${data.world.num_images}
  resolution: ${data.world.resolution}
  seed: 2000
train:
  _target_: datamodules.augmented.synthetic_test_set
  _partial_: true
  world: ${data.render_world}
  size: ${data.image_size}
  cache_root: ${paths.cache_dir}/synth
