"""Initialisation of the VUS network from local files only (nothing is ever downloaded).

Accepted files (``torch.load(..., weights_only=True)``):
  - a torchvision detection state dict, e.g. the COCO ``maskrcnn_resnet50_fpn`` weights a user already
    has (keys ``backbone.body.*``, ``backbone.fpn.*``, ``rpn.*``, ``roi_heads.*``), or a training-script
    checkpoint holding it under ``"model"``;
  - a Lightning checkpoint of this project (``"state_dict"`` with keys ``model.backbone.main.*`` ...),
    e.g. the ``pretrain_main`` / ``pretrain_aux`` stages;
  - a bare ``BackboneWithFPN`` state dict (``body.*``, ``fpn.*``).
"""

from __future__ import annotations

import logging
from pathlib import Path

from torch import Tensor, nn

log = logging.getLogger(__name__)

#: Prefix of the network inside our LightningModule's state dict.
LIT_PREFIX = "model."


def load_state_dict_file(path: str | Path) -> dict[str, Tensor]:
    """Read a weights file into a flat state dict of the network (Lightning wrapper prefix removed)."""
    from vusnet.checkpoints import read_checkpoint

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file {path} does not exist (initialisation reads local files only)")
    obj = read_checkpoint(path, map_location="cpu", require=())  # weights_only; damaged files named
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        sd = obj["state_dict"]
        if any(k.startswith(LIT_PREFIX) for k in sd):
            sd = {k[len(LIT_PREFIX) :]: v for k, v in sd.items() if k.startswith(LIT_PREFIX)}
        return sd
    if isinstance(obj, dict) and "model" in obj and isinstance(obj["model"], dict):
        return obj["model"]
    if isinstance(obj, dict) and all(isinstance(v, Tensor) or _is_extra_state(v) for v in obj.values()):
        return obj
    raise ValueError(f"{path}: expected a state dict, a Lightning checkpoint ('state_dict') or {{'model': ...}}")


def _is_extra_state(value) -> bool:
    """A module's extra state in a state dict (the crop head's memory: a dict of tensors)."""
    return isinstance(value, dict) and all(isinstance(v, Tensor) for v in value.values())


def backbone_state(sd: dict[str, Tensor], source: str = "main") -> dict[str, Tensor]:
    """The FPN-backbone part of a network state dict, keys relative to ``BackboneWithFPN``.

    ``source`` picks ``backbone.main`` or ``backbone.aux`` in our checkpoints (a single-backbone checkpoint
    only has ``main``); torchvision checkpoints have one ``backbone``.
    """
    for prefix in (f"backbone.{source}.", "backbone.main.", "backbone."):
        out = {k[len(prefix) :]: v for k, v in sd.items() if k.startswith(prefix)}
        out = {k: v for k, v in out.items() if k.startswith(("body.", "fpn."))}
        if out:
            return out
    out = {k: v for k, v in sd.items() if k.startswith(("body.", "fpn."))}
    if not out:
        raise ValueError(f"no backbone weights found (looked for backbone.{source}.*, backbone.*, body.*/fpn.*)")
    return out


def load_matching(module: nn.Module, sd: dict[str, Tensor], what: str) -> tuple[list[str], list[str]]:
    """Copy every tensor of ``sd`` whose key and shape exist in ``module``; log what was skipped. Extra state
    (the crop head's memory of training crops) is training state, not weights: it is skipped.

    Returns (loaded keys, skipped keys). Raises if nothing matched (a wrong file is an error, not a
    silently random network).
    """
    own = module.state_dict()
    loaded, skipped = [], []
    for k, v in sd.items():
        if isinstance(v, Tensor) and isinstance(own.get(k), Tensor) and own[k].shape == v.shape:
            loaded.append(k)
        else:
            skipped.append(k)
    if not loaded:
        raise ValueError(f"{what}: no tensor matched the network (first keys: {list(sd)[:5]})")
    module.load_state_dict({k: sd[k] for k in loaded}, strict=False)
    missing = [k for k in own if k not in set(loaded) and not k.endswith("num_batches_tracked")]
    log.info(
        "%s: loaded %d tensors, skipped %d (shape/key mismatch), %d network tensors untouched",
        what,
        len(loaded),
        len(skipped),
        len(missing),
    )
    if skipped:
        log.info("%s: skipped e.g. %s", what, skipped[:8])
    return loaded, skipped


def to_network_keys(sd: dict[str, Tensor], has_aux: bool) -> dict[str, Tensor]:
    """Map a torchvision detection state dict (one ``backbone``) onto our key layout: its backbone goes to
    ``backbone.main`` and, with two backbones, also to ``backbone.aux``; ``rpn.*``/``roi_heads.*`` as is."""
    if any(k.startswith("backbone.main.") for k in sd):
        return dict(sd)
    out = {}
    for k, v in sd.items():
        if k.startswith("backbone."):
            rest = k[len("backbone.") :]
            out[f"backbone.main.{rest}"] = v
            if has_aux:
                out[f"backbone.aux.{rest}"] = v
        else:
            out[k] = v
    return out
