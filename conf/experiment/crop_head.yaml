# @package _global_
# The CPU default (make train) with the part mask and the state vector from a head of their own on each
# car's crop of the image (model.crop_head), which also trains on a memory of its last 1024 crops of
# uncommon cars, 32 of them per step. On the test split its part mask beats the whole car on the GT boxes
# (0.226 against 0.168) where the FPN heads stay below it (README, "A head of its own on each car's
# pixels"): `make train ARGS="experiment=crop_head"`.
model:
  model:
    crop_head: true
    crop_rois: 2                # 2 jittered RoIs of each uncommon car for the crop head only
    crop_memory: 1024
    crop_memory_batch: 32
    state_on: uncommon          # the crop head's state vector learns from uncommon cars only
    state_pos_weight: 2.0
    part_pos_weight: 3.0        # the release's 10 marks most of a car as its part at 0.5
