# @package _global_
# Time every training hook (Lightning's simple profiler, printed at the end and written to the run folder).
defaults:
  - default

trainer:
  max_epochs: 1
  profiler:
    _target_: lightning.pytorch.profilers.SimpleProfiler
    dirpath: ${paths.output_dir}
    filename: profile
