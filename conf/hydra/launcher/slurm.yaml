# Jobs of a sweep as SLURM jobs (hydra-submitit-launcher: pip install -e .[slurm]).
#   vusnet-train -m hydra/launcher=slurm experiment=size_5k,size_10k,size_25k trainer=ddp \
#       hydra.launcher.partition=gpu hydra.launcher.gpus_per_node=4 hydra.launcher.tasks_per_node=4
# tasks_per_node = trainer.devices: SLURM starts one process per GPU and Lightning's SLURM environment
# makes them the DDP ranks (set trainer.num_nodes with nodes > 1). Logs of submitit go to .submitit/ in
# the sweep folder; each job's own folder is outputs/multirun/<date>/<time>/<job number>.
defaults:
  - submitit_slurm

submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 1440
nodes: 1
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8
mem_gb: 64
partition: ${oc.env:SLURM_PARTITION,null}
account: ${oc.env:SLURM_ACCOUNT,null}
array_parallelism: 16
