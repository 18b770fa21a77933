# vusnet-export ckpt_path=CKPT [format=onnx|torchscript] [out=FILE] [image=FILE]: the inference network
# (boxes, labels, scores, masks, part masks, states) as ONNX or TorchScript, traced on an example image
# and checked against PyTorch on it (vusnet.export; ONNX needs the `export` extra).
defaults:
  - paths: default
  - _self_
task_name: export
ckpt_path: ???
format: onnx
# Output file; null: <outputs>/export/model.onnx or model.pt
out: null
# The example image the graph is traced on and checked with (resized to image_size when that is set);
# null: a random image of image_size.
image: null
# (width, height) of the example; null: the network's max_size x min_size.
image_size: null
opset: 17
# Run the exported file on the example and compare with PyTorch (max abs difference <= atol).
check: true
atol: 0.001
seed: 0
hydra:
  run:
    dir: ${paths.output_root}/export/runs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  job:
    chdir: false
