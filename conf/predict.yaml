# vusnet-predict ckpt_path=... input=FILE|DIR output=DIR: overlays in the style of the paper's Fig. 1
# (common cars green, uncommon red with the part mask and state text) and one JSON per image.
defaults:
  - paths: default
  - hydra: default
  - _self_
task_name: predict
ckpt_path: ???
input: ???
output: ${paths.output_root}/predictions
score_thresh: 0.5
# A VHI checkpoint: (person, vehicle) pairs whose top score is >= pair_thresh are drawn and listed (`vhi`).
pair_thresh: 0.3
device: cpu
# Resize inputs to this (width, height) before inference; null keeps them (the model resizes again).
image_size: null
# input=VIDEO.mp4 writes <output>/<name>.mp4 (annotated) and <output>/<name>/frame_NNNNNN.json; a folder of
# frames does the same with video=true, at fps frames per second (a video file keeps its own rate).
video: false
fps: 10
hydra:
  run:
    dir: ${paths.output_root}/predict/${now:%Y-%m-%d}/${now:%H-%M-%S}
