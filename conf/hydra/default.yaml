# Runs in outputs/runs/<date>/<time>, sweeps in outputs/multirun/<date>/<time>/<job number>.
run:
  dir: ${paths.output_root}/runs/${now:%Y-%m-%d}/${now:%H-%M-%S}
sweep:
  dir: ${paths.output_root}/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
job_logging:
  handlers:
    file:
      filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
