# vusnet-train: the composed training configuration. Groups mirror the code:
#   data/ (datamodules), augment/ (augment.edit settings), model/ (vusnet.lit + vusnet.models),
#   trainer/, callbacks/, logger/, paths/, hydra/, experiment/ (overrides only).
defaults:
  - paths: default
  - hydra: default
  - data: synthetic
  - augment: vus
  - model: vus_cpu
  - trainer: cpu
  - callbacks: default
  - logger: tensorboard
  - experiment: null
  - _self_

task_name: train
seed: 0
# Continue from this checkpoint (set by resume=<run dir>; also usable directly).
ckpt_path: null
run_test: true
# What a sweeper optimises and the best checkpoint tracks.
optimized_metric: val/segm_map
