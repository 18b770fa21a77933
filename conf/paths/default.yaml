# Where things go. OUTPUTS overrides with VUSNET_OUTPUTS (tests use a temporary folder).
root_dir: ${oc.env:VUSNET_ROOT,${hydra:runtime.cwd}}
output_root: ${oc.env:VUSNET_OUTPUTS,${paths.root_dir}/outputs}
cache_dir: ${paths.output_root}/cache
shared_dir: ${oc.env:VUSNET_SHARED,${paths.root_dir}/../shared}
output_dir: ${hydra:runtime.output_dir}
