"""Backbones of the VUS network: ResNet/MobileNet FPNs, frozen wrappers and the two-backbone fusion.

Every backbone here maps a padded image batch ``(B, 3, H, W) float32`` (normalised) to an ordered dict
of FPN levels ``{name: (B, C, H / stride, W / stride)}`` and exposes ``out_channels`` (torchvision's
``BackboneWithFPN`` contract), so the RPN and RoI heads of torchvision plug in unchanged.

Weights are never downloaded: every torchvision builder is called with ``weights=None``; trained weights
come from local files (``vusnet.models.init``).
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn
from torchvision.models.detection.backbone_utils import mobilenet_backbone, resnet_fpn_backbone
from torchvision.ops.misc import FrozenBatchNorm2d

#: Backbone names accepted by :func:`build_fpn_backbone`.
BACKBONE_NAMES = ("resnet50", "resnet18", "resnet34", "resnet101", "mobilenet_v3_large", "mobilenet_v3")
#: The paper's network-structure table (Sec. "Performance Analysis"): which backbones exist and learn.
BACKBONE_MODES = ("two_frozen", "single_frozen", "single_trainable")
#: Per-level fusion of the main and auxiliary FPN outputs.
FUSIONS = ("concat", "concat_reduce", "sum")


def build_fpn_backbone(name: str, trainable_layers: int = 5, norm: str = "frozen_bn") -> nn.Module:
    """A randomly initialised torchvision FPN backbone (``weights=None``: nothing is downloaded).

    Args:
        name: one of :data:`BACKBONE_NAMES` (``mobilenet_v3`` = ``mobilenet_v3_large``).
        trainable_layers: how many stages of the trunk keep ``requires_grad`` (torchvision's meaning;
            5 = all ResNet stages, 6 = all MobileNet blocks). Frozen backbones are frozen as a whole (FPN
            included) by :func:`freeze_` regardless of this value.
        norm: ``frozen_bn`` (torchvision's FrozenBatchNorm2d: statistics and affine fixed, the standard
            for detection fine-tuning with batch 2) or ``bn`` (ordinary BatchNorm2d, training from scratch).

    Randomly initialised, frozen backbones give weak features (ResNet50 outputs grow to std ~40 with
    identity FrozenBatchNorm statistics, MobileNetV3's vanish): freeze only trained weights from local
    files, or train a random one (``single_trainable``, ``norm=bn``).

    Returns:
        ``BackboneWithFPN`` with ``out_channels == 256``. ResNets give levels ``'0'..'3'`` (strides
        4-32) and ``'pool'``; MobileNetV3 gives ``'0', '1'`` (strides 16, 32) and ``'pool'``.
    """
    if norm not in ("frozen_bn", "bn"):
        raise ValueError(f"model.norm: expected 'frozen_bn' or 'bn', got {norm!r}")
    norm_layer = FrozenBatchNorm2d if norm == "frozen_bn" else nn.BatchNorm2d
    if name.startswith("resnet"):
        if name not in BACKBONE_NAMES:
            raise ValueError(f"model.backbone: expected one of {BACKBONE_NAMES}, got {name!r}")
        return resnet_fpn_backbone(
            backbone_name=name, weights=None, norm_layer=norm_layer, trainable_layers=min(trainable_layers, 5)
        )
    if name in ("mobilenet_v3", "mobilenet_v3_large"):
        return mobilenet_backbone(
            backbone_name="mobilenet_v3_large",
            weights=None,
            fpn=True,
            norm_layer=norm_layer,
            trainable_layers=min(trainable_layers, 6),
        )
    raise ValueError(f"model.backbone: expected one of {BACKBONE_NAMES}, got {name!r}")


def roi_feature_names(name: str) -> list[str]:
    """FPN levels the RoIAlign pools read (``'pool'`` is for the RPN only, as in torchvision)."""
    return ["0", "1"] if name.startswith("mobilenet") else ["0", "1", "2", "3"]


def num_fpn_levels(name: str) -> int:
    """Number of feature maps the backbone returns (RoI levels + ``'pool'``)."""
    return len(roi_feature_names(name)) + 1


def freeze_(module: nn.Module) -> nn.Module:
    """Freeze ``module`` in place: ``requires_grad=False`` on every parameter, eval mode."""
    for p in module.parameters():
        p.requires_grad_(False)
    return module.eval()


def _run(module: nn.Module, frozen: bool, images: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
    # A frozen backbone runs without autograd: no graph is recorded for it, which is what makes two
    # frozen backbones cheaper to train than one trainable one.
    if frozen:
        with torch.no_grad():
            return module(images)
    return module(images)


class _FusedBackboneBase(nn.Module):
    """Keeps frozen members in eval mode whatever ``train()`` is called with, so even ordinary
    BatchNorm layers of a frozen backbone never update their running statistics."""

    frozen: dict[str, bool]

    def train(self, mode: bool = True):
        super().train(mode)
        for name, is_frozen in self.frozen.items():
            if is_frozen:
                getattr(self, name).eval()
        return self


class SingleBackboneFPN(_FusedBackboneBase):
    """One FPN backbone (the ``single_frozen`` / ``single_trainable`` rows of the paper's table).

    Stored under ``.main`` so checkpoints share key names with :class:`TwoBackboneFPN`.
    """

    def __init__(self, main: nn.Module, frozen: bool):
        super().__init__()
        self.main = freeze_(main) if frozen else main
        self.frozen = {"main": frozen}
        self.out_channels = main.out_channels

    def forward(self, images: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
        return _run(self.main, self.frozen["main"], images)


class TwoBackboneFPN(_FusedBackboneBase):
    """Main (car features) and auxiliary (general features) FPN backbones, both frozen, fused per level.

    Fusion, per FPN level (``'0'..'3'`` and ``'pool'``):
      - ``concat``: channel concatenation, ``out_channels = C_main + C_aux`` (512; the authors' release,
        heads then run on 512 channels);
      - ``concat_reduce``: concatenation then a trainable 1x1 conv per level back to ``C_main`` (256);
      - ``sum``: element-wise sum, ``out_channels = C_main`` (requires equal channel counts).
    """

    def __init__(self, main: nn.Module, aux: nn.Module, fusion: str = "concat", frozen: bool = True):
        super().__init__()
        if fusion not in FUSIONS:
            raise ValueError(f"model.fusion: expected one of {FUSIONS}, got {fusion!r}")
        self.main = freeze_(main) if frozen else main
        self.aux = freeze_(aux) if frozen else aux
        self.frozen = {"main": frozen, "aux": frozen}
        self.fusion = fusion
        c_main, c_aux = main.out_channels, aux.out_channels
        if fusion == "sum" and c_main != c_aux:
            raise ValueError(f"model.fusion=sum needs equal channels, got main {c_main} and aux {c_aux}")
        self.reduce = None
        if fusion == "concat_reduce":
            # One trainable 1x1 conv per level (MobileNet FPNs use a subset of these names).
            self.reduce = nn.ModuleDict(
                {name: nn.Conv2d(c_main + c_aux, c_main, kernel_size=1) for name in ("0", "1", "2", "3", "pool")}
            )
        self.out_channels = c_main + c_aux if fusion == "concat" else c_main

    def forward(self, images: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
        f_main = _run(self.main, self.frozen["main"], images)
        f_aux = _run(self.aux, self.frozen["aux"], images)
        if list(f_main) != list(f_aux):
            raise ValueError(f"main and aux backbones return different FPN levels: {list(f_main)} vs {list(f_aux)}")
        out: OrderedDict[str, torch.Tensor] = OrderedDict()
        for name, a in f_main.items():
            b = f_aux[name]
            if self.fusion == "sum":
                out[name] = a + b
            else:
                cat = torch.cat([a, b], dim=1)
                out[name] = self.reduce[name](cat) if self.reduce is not None else cat
        return out


def build_backbones(
    backbone: str = "resnet50",
    backbones: str = "two_frozen",
    fusion: str = "concat",
    aux_backbone: str | None = None,
    trainable_layers: int = 3,
    norm: str = "frozen_bn",
) -> nn.Module:
    """The feature extractor of the VUS network for one row of the paper's network-structure table.

    Args:
        backbone: main backbone name (:data:`BACKBONE_NAMES`).
        backbones: ``two_frozen`` (the paper: both frozen), ``single_frozen``, ``single_trainable``.
        fusion: see :class:`TwoBackboneFPN` (used with ``two_frozen`` only).
        aux_backbone: auxiliary backbone name; defaults to ``backbone``.
        trainable_layers: trunk stages trained by ``single_trainable``.
        norm: ``frozen_bn`` or ``bn`` (see :func:`build_fpn_backbone`).
    """
    if backbones not in BACKBONE_MODES:
        raise ValueError(f"model.backbones: expected one of {BACKBONE_MODES}, got {backbones!r}")
    if backbones == "single_trainable":
        return SingleBackboneFPN(build_fpn_backbone(backbone, trainable_layers, norm), frozen=False)
    main = build_fpn_backbone(backbone, 0, norm)
    if backbones == "single_frozen":
        return SingleBackboneFPN(main, frozen=True)
    aux_name = aux_backbone or backbone
    if num_fpn_levels(aux_name) != num_fpn_levels(backbone):
        raise ValueError(f"model.aux_backbone {aux_name!r} returns other FPN levels than model.backbone {backbone!r}")
    return TwoBackboneFPN(main, build_fpn_backbone(aux_name, 0, norm), fusion, frozen=True)
