"""LightningModules of vusnet."""

from __future__ import annotations

import importlib
from pathlib import Path

from vusnet.lit.module import VUSLitModule

__all__ = ["VUSLitModule", "lit_class_of"]

#: Checkpoint key naming the LightningModule class that wrote it (absent: :class:`VUSLitModule`).
LIT_MODULE_KEY = "vusnet_lit_module"


def lit_class_of(ckpt_path: str | Path) -> type:
    """The LightningModule class that wrote a checkpoint (``vusnet.lit.vhi.VHILitModule`` for VHI runs),
    :class:`VUSLitModule` for checkpoints without the key or files that cannot be read here (loading them
    reports the problem)."""
    import torch

    try:
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True, mmap=True)
    except Exception:  # noqa: BLE001 - the loader that follows names what is wrong with the file
        return VUSLitModule
    name = ckpt.get(LIT_MODULE_KEY) if isinstance(ckpt, dict) else None
    if not isinstance(name, str) or not name.startswith("vusnet.lit."):
        return VUSLitModule
    module, _, cls = name.rpartition(".")
    return getattr(importlib.import_module(module), cls)
