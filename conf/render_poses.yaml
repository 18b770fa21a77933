# vusnet-render-poses: real ApolloCar3D poses drawn as shaded depth (a visual check of the pose convention).
defaults:
  - paths: default
  - _self_

models_dir: ${vusnet_shared:}/apollocar3d/car_models_json
poses_dir: ${vusnet_shared:}/apollocar3d/car_poses
out: ${paths.output_root}/poses_preview.png
num: 6  # pose files drawn
width: 846  # tile width in pixels

hydra:
  run:
    dir: ${vusnet_outputs:}/render_poses/${now:%Y-%m-%d}/${now:%H-%M-%S}
  job:
    chdir: false
