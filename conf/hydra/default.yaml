# Runs in outputs/runs/<date>/<time>, sweeps in outputs/multirun/<date>/<time>/<job number>.
# Launchers and sweepers (each needs its extra installed): hydra/launcher=local_parallel (joblib, the
# `joblib` extra), hydra/launcher=slurm (submitit, `slurm`), hydra/sweeper=search (Optuna, `optuna`).
run:
  dir: ${vusnet_outputs:}/runs/${now:%Y-%m-%d}/${now:%H-%M-%S}
sweep:
  # ${vusnet_outputs:} is paths.output_root (VUSNET_OUTPUTS, else <VUSNET_ROOT or the working directory>/outputs)
  dir: ${vusnet_outputs:}/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
job_logging:
  handlers:
    file:
      filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
callbacks:
  # Lists every job's status (status.json) at the end of a sweep; exit status 1 when any job failed.
  sweep_summary:
    _target_: vusnet.cli.train.SweepSummary
