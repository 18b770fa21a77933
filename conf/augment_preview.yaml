# vusnet-augment: a PNG grid of source images beside their VUS edits with label overlays
# (instance orange, part blue, state text), like the paper's figure of edited results.
#   vusnet-augment                          # 6 scenes, inverse warp
#   vusnet-augment augment.edit.warp=forward_knn preview.num=4
defaults:
  - paths: default
  - hydra: default
  - augment: vus
  - _self_

task_name: augment_preview
seed: 0
preview:
  num: 6                  # source images
  source: real            # real: ApolloCar3D models + car_poses, rendered shaded (no real images shipped)
  models_dir: ${paths.shared_dir}/apollocar3d/car_models_json
  parts_dir: null         # vusnet-parts/1 files <model>.json; null: annotate the models automatically
  poses_dir: ${paths.shared_dir}/apollocar3d/car_poses
  width: 1692             # source resolution (ApolloCar3D half resolution)
  p_edit: 1.0             # preview edits every eligible car (when augment.edit is set)
  p_human: null           # null: augment.edit.p_human (augment=vus_vhi adds people); a number overrides it
  zoom: true              # crop each pair around the edited cars
  cell_width: 640         # width of each image in the grid
  out: ${paths.output_dir}/augment_preview.png
