"""bfloat16 compute for the convolution-heavy parts of a detector, float32 for its geometry.

Lightning's ``precision=bf16-mixed`` autocasts the whole forward. In torchvision's Mask R-CNN that
includes the geometry: the anchors are made in the features' dtype, so anchors, proposals and boxes come
out in bfloat16, whose 8-bit mantissa puts a 424-pixel image's coordinates on a 2-pixel grid; trained
from random weights that way on the CPU, the VUS network's loss went to NaN within 70 steps.
:func:`compute_in_bf16_` instead runs chosen submodules (the backbone, the RPN's conv, the box and mask
heads) under autocast and hands their outputs on as float32, so anchors, proposals, boxes, RoIAlign's
coordinates and every loss stay in float32 while the convolutions and fully connected layers, most of a
step's arithmetic, run in bfloat16.

It is installed with forward hooks: the modules and their state-dict keys are unchanged, so checkpoints
load the same with it on or off.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Iterable
from typing import Any

import torch
from torch import nn
from torch.utils.hooks import RemovableHandle

log = logging.getLogger(__name__)

#: Values of ``VUSMaskRCNN(mixed_precision=...)``: ``off`` (float32), ``bf16`` (always), ``auto``
#: (bfloat16 where the device computes it natively: a CPU with AVX512-BF16 or AMX, a CUDA GPU with bf16).
MIXED_PRECISION_MODES = ("off", "bf16", "auto")


@functools.cache
def native_bf16(device_type: str) -> bool:
    """Whether devices of ``device_type`` compute bfloat16 natively (emulated, it is slower than float32)."""
    if device_type == "cuda":
        native = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    elif device_type == "cpu":
        checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
        native = any(bool(getattr(torch.cpu, name, lambda: False)()) for name in checks)
    else:
        native = False
    log.info("mixed_precision=auto on %s: %s", device_type, "bfloat16" if native else "float32")
    return native


def to_float32(value: Any) -> Any:
    """``value`` with every bfloat16 tensor in it (nested dicts, lists, tuples) cast to float32."""
    if isinstance(value, torch.Tensor):
        return value.float() if value.dtype == torch.bfloat16 else value
    if isinstance(value, dict):
        return type(value)((k, to_float32(v)) for k, v in value.items())
    if isinstance(value, list | tuple):
        return type(value)(to_float32(v) for v in value)
    return value


def _first_tensor(value: Any) -> torch.Tensor | None:
    if isinstance(value, torch.Tensor):
        return value
    items = value.values() if isinstance(value, dict) else value if isinstance(value, list | tuple) else ()
    for v in items:
        found = _first_tensor(v)
        if found is not None:
            return found
    return None


class _Bf16Hooks:
    """The pre-hook enters autocast for the module's forward, the (always-called) forward hook leaves it
    and casts the outputs; a stack keeps nested or re-entrant calls paired."""

    def __init__(self, mode: str):
        self.mode = mode
        self.stack: list[torch.autocast | None] = []

    def before(self, module: nn.Module, args: tuple) -> None:
        tensor = _first_tensor(args)
        if (
            tensor is None
            or not tensor.is_floating_point()
            or not (self.mode == "bf16" or native_bf16(tensor.device.type))
        ):
            self.stack.append(None)
            return
        ctx = torch.autocast(device_type=tensor.device.type, dtype=torch.bfloat16)
        ctx.__enter__()
        self.stack.append(ctx)

    def after(self, module: nn.Module, args: tuple, output: Any) -> Any:
        ctx = self.stack.pop() if self.stack else None
        if ctx is None:
            return None
        ctx.__exit__(None, None, None)
        return to_float32(output)


def compute_in_bf16_(modules: Iterable[nn.Module], mode: str = "bf16") -> list[RemovableHandle]:
    """Run each module's forward under bfloat16 autocast and return its outputs as float32 (in place).

    Args:
        modules: the modules to compute in bfloat16 (each gets its own hooks; do not pass a module and
            one of its children).
        mode: ``bf16`` or ``auto`` (bfloat16 only on a device that computes it natively, decided once per
            device type); ``off`` installs nothing.

    Returns:
        The hooks' handles: ``handle.remove()`` for each undoes it.
    """
    if mode not in MIXED_PRECISION_MODES:
        raise ValueError(f"model.mixed_precision: expected one of {MIXED_PRECISION_MODES}, got {mode!r}")
    handles: list[RemovableHandle] = []
    if mode == "off":
        return handles
    for module in modules:
        hooks = _Bf16Hooks(mode)
        handles.append(module.register_forward_pre_hook(hooks.before))
        handles.append(module.register_forward_hook(hooks.after, always_call=True))
    return handles
