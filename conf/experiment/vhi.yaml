# @package _global_
# The paper's VHI stage: the multi-stream VHI head trained on a fixed, trained VUS(+person) detector, on
# VUS + VHI data. The detector comes from a run of experiment=vhi_detector (or any VUS run with
# model.model.person_head=true and the same model config):
#   vusnet-train experiment=vhi_detector
#   vusnet-train experiment=vhi model.model.weights=RUN/checkpoints/best.ckpt   (or VHI_DETECTOR_WEIGHTS=...)
# End to end instead: experiment=vhi_cpu (model.freeze_detector=false).
defaults:
  - vhi_cpu

model:
  freeze_detector: true
  model:
    weights: ${oc.env:VHI_DETECTOR_WEIGHTS}
