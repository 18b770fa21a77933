# Jobs of a sweep in parallel processes on this machine (hydra-joblib-launcher: pip install -e .[joblib]).
#   vusnet-train -m hydra/launcher=local_parallel experiment=envmap_on,envmap_off
# Each job is a separate process, so a job that crashes its process is recorded as failed by Hydra and
# the others go on. Data loader workers run inside each job: n_jobs x data.num_workers processes in all.
defaults:
  - joblib

n_jobs: ${oc.env:VUSNET_SWEEP_JOBS,2}
backend: loky
prefer: processes
verbose: 0
