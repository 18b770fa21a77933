# vusnet-eval ckpt_path=... [data=...]: test a checkpoint, print a table, write metrics.json.
defaults:
  - paths: default
  - hydra: default
  - data: synthetic
  - augment: vus
  - trainer: cpu
  - _self_
task_name: eval
seed: 0
ckpt_path: ???
# Evaluate the val split instead of test with split=val. split=train_edits evaluates the training images
# edited as in training, with the draw of epoch edit_epoch (one no fit reaches): whether the heads learn
# from the edits at all. Those are training images: its metrics are named train_edits/*, never val or test.
split: test
edit_epoch: 1000
# A checkpoint of a vusnet-train run is evaluated on that run's data config (RUN/.hydra/config.yaml) with the
# command line's data.* overrides; data=NAME or data_from_run=false composes conf/data/NAME.yaml instead.
data_from_run: true
trainer:
  logger: false
hydra:
  run:
    dir: ${paths.output_root}/eval/${now:%Y-%m-%d}/${now:%H-%M-%S}
