# vusnet-bench NAME [bench.KEY=VALUE ...]: one benchmark (conf/bench/NAME.yaml), a table on stdout and its
# JSON under outputs/bench/NAME.json (bench.out=FILE). The command rewrites its first word NAME to
# bench=NAME and a KEY=VALUE without a dot to bench.KEY=VALUE, so `vusnet-bench augment fidelity=true
# hydra.run.dir=outputs/x` works. Every key of conf/bench/NAME.yaml but `name` is passed to
# vusnet.bench.NAME.main as KEY=VALUE.
defaults:
  - paths: default
  - bench: ???
  - _self_

hydra:
  run:
    dir: ${vusnet_outputs:}/bench/runs/${bench.name}/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: ${vusnet_outputs:}/bench/multirun/${bench.name}/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
