# vusnet-train: the composed training configuration. Groups mirror the code:
#   data/ (datamodules), augment/ (augment.edit settings), model/ (vusnet.lit + vusnet.models),
#   trainer/, callbacks/, logger/, paths/, hydra/, experiment/ (overrides only), debug/.
defaults:
  # first: the experiment and debug files (# @package _global_) override this file's own keys below
  - _self_
  - paths: default
  - hydra: default
  - data: synthetic
  - augment: vus
  - model: vus_cpu
  - trainer: cpu
  - callbacks: default
  - logger: tensorboard
  - experiment: null
  # debug=fdr|overfit|limit|profiler|default (conf/debug/): applied last, over the experiment
  - debug: null

task_name: train
seed: 0
# Continue from this checkpoint (set by resume=<run dir>; also usable directly).
ckpt_path: null
run_test: true
# What a sweeper optimises and the best checkpoint tracks.
optimized_metric: val/segm_map
# Labels of the run: written to status.json and given to the wandb logger.
tags: [dev]
extras:
  # Print the composed config as a tree when the run starts (rank zero).
  print_config: true
