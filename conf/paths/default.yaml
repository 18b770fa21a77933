# Where things go. VUSNET_OUTPUTS moves every output (tests use a temporary folder).
root_dir: ${oc.env:VUSNET_ROOT,${hydra:runtime.cwd}}
# $VUSNET_OUTPUTS, else <$VUSNET_ROOT or the working directory>/outputs (augment.paths.output_root)
output_root: ${vusnet_outputs:}
cache_dir: ${paths.output_root}/cache
# $VUSNET_SHARED, else ../shared beside the checkout (vusnet.paths.SHARED_DIR)
shared_dir: ${vusnet_shared:}
output_dir: ${hydra:runtime.output_dir}
