"""Networks of vusnet: the two-backbone multi-task VUS Mask R-CNN and its parts, the multi-stream VHI network."""

from vusnet.models.backbones import SingleBackboneFPN, TwoBackboneFPN, build_backbones, build_fpn_backbone
from vusnet.models.vhi import VHINet
from vusnet.models.vus_rcnn import LOSS_NAMES, VUSMaskRCNN

__all__ = [
    "LOSS_NAMES",
    "SingleBackboneFPN",
    "TwoBackboneFPN",
    "VHINet",
    "VUSMaskRCNN",
    "build_backbones",
    "build_fpn_backbone",
]
