# vusnet-bench augment: VUS editing per edited vehicle by stage; fidelity=true adds PSNR / SSIM of edits
# against 3D-rendered openings (fidelity_source=synthetic|real|both).
name: augment
repeat: 3
train_width: 1333
speed: true
fidelity: false
files: 6
fidelity_source: synthetic
pairs: 24
fidelity_resolution: 846x677
world_models: synthetic
world: ""  # an existing paired world (skips the build)
models_dir: ${vusnet_shared:}/apollocar3d/car_models_json
parts_dir: auto
poses_dir: ${vusnet_shared:}/apollocar3d/car_poses
relight: true  # relight the moved outer side (EditConfig.relight); false: the warped colours as they are
lamp_emission: ""  # a lit lamp's emission (empty: the middle of EditConfig.lamp_emission)
grain: true  # top up the sensor noise of the synthesised pixels (EditConfig.grain); false: leave them smooth
out: ""
