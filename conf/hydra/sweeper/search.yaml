# Hyper-parameter search with Optuna (hydra-optuna-sweeper: pip install -e .[optuna]). Every trial
# returns the test/val value named by `optimized_metric` (NaN when it was not logged or the trial
# failed: Optuna records that trial as failed and goes on).
#   vusnet-train -m hydra/sweeper=search experiment=cmp_ours_ours optimized_metric=val/segm_map \
#       hydra.sweeper.n_trials=20 'model.lr=interval(0.0005,0.01)' 'model.warmup_iters=choice(100,500,1000)'
# Without search-space overrides it searches the space below.
defaults:
  - optuna

direction: maximize
study_name: ${task_name}
storage: null
n_trials: 20
n_jobs: 1
# A failed trial (NaN) is recorded as failed; the search goes on whatever the share of failures.
max_failure_rate: 1.0
sampler:
  seed: ${seed}
params:
  model.lr: tag(log, interval(0.0005, 0.01))
  model.weight_decay: tag(log, interval(1e-5, 1e-3))
