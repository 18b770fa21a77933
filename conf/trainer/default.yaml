_target_: lightning.Trainer
default_root_dir: ${paths.output_dir}
accelerator: auto
devices: 1
max_epochs: 13
max_steps: -1
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
precision: 32-true
log_every_n_steps: 10
check_val_every_n_epoch: 1
num_sanity_val_steps: 0
deterministic: false
# Our sampler shards by rank itself (and carries the epoch into each sample's seed).
use_distributed_sampler: false
