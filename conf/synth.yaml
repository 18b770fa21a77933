# vusnet-synth: build the built-in synthetic ApolloCar3D-format world (datamodules/synthetic).
#   vusnet-synth out=DIR num_images=N num_test_images=M seed=S resolution=W,H
#                [models_dir=... parts_dir=... poses_dir=... backgrounds_dir=... paired=true]
defaults:
  - _self_
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

out: ${oc.env:VUSNET_OUTPUTS,outputs}/synth_world
num_images: 200          # train + val images (the last val_fraction of them are val)
num_test_images: 50      # VUS-format test images with 3D-rendered uncommon states
seed: 0
resolution: [846, 677]   # W, H; 1/4 of ApolloCar3D's 3384 x 2710
val_fraction: 0.1
num_models: 12           # procedural models (sedan, hatchback, SUV in turn); ignored with models_dir
uncommon_fraction: 0.5   # fraction of test cars in an uncommon state
cars_per_image: [2, 7]
min_area: 64             # test cars with fewer visible pixels get no COCO annotation
jpeg_quality: 95
paired: false            # also write paired/ (closed + opened renders of the same scene)
num_pairs: null          # default: num_test_images
models_dir: null         # real ApolloCar3D model JSONs instead of procedural models
parts_dir: null          # their vusnet-parts/1 annotations (<parts_dir>/<model>.json)
poses_dir: null          # real car_poses files, used as they are
backgrounds_dir: null    # photos used as backgrounds
workers: 2               # processes; the output does not depend on it
preview: true            # write <out>/preview.png (test images with labels drawn)
preview_images: 6
progress: true
overwrite: false         # replace a world (complete, or partial from an interrupted build) already in out

hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
