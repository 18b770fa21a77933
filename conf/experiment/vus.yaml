# @package _global_
# Stage 3, the paper's VUS network: both pre-trained backbones frozen (main from pretrain_main, auxiliary
# from pretrain_aux), fused per FPN level, heads trained on on-the-fly VUS edits:
#   vusnet-train experiment=vus model.model.main_weights=RUN1/checkpoints/best.ckpt \
#                model.model.aux_weights=RUN2/checkpoints/best.ckpt
# (or set VUS_MAIN_WEIGHTS / VUS_AUX_WEIGHTS; without either the run stops naming the missing key).
# A single-backbone checkpoint stores its backbone as the main one: aux_source=main reads it from there.
defaults:
  - override /augment: vus

model:
  model:
    backbones: two_frozen
    part_head: true
    state_head: mask_branch
    main_weights: ${oc.env:VUS_MAIN_WEIGHTS}
    aux_weights: ${oc.env:VUS_AUX_WEIGHTS}
    aux_source: main
