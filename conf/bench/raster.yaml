# vusnet-bench raster: augment.raster on real ApolloCar3D cars at real poses (speed at full and half
# resolution against a numpy z-buffer; accuracy against brute-force ray casting).
name: raster
models_dir: ${vusnet_shared:}/apollocar3d/car_models_json
poses_dir: ${vusnet_shared:}/apollocar3d/car_poses
repeat: 15
accuracy: true
threads: 1
out: ""
