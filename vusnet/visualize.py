"""Overlays of network inputs, targets and predictions (tensors) with :mod:`augment.overlay`, the one drawer.

Callers pass an image (3, H, W) float in [0, 1] or uint8 (a network input) or (H, W, 3) uint8 RGB, and
per-instance tensors or arrays in that image's pixels.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from augment import overlay
from augment.overlay import COLOURS, PART_COLOUR, state_text
from augment.vocab import CATEGORY_PERSON, INTERACTION_LABELS, MOVABLE_PARTS

__all__ = [
    "COLOURS",
    "PART_COLOUR",
    "draw_instances",
    "draw_prediction",
    "draw_target",
    "draw_vhi_prediction",
    "state_text",
    "to_uint8_rgb",
]


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def to_uint8_rgb(image) -> np.ndarray:
    """(3, H, W) float in [0, 1] or uint8, or (H, W, 3) uint8 -> contiguous (H, W, 3) uint8 RGB copy."""
    a = _np(image)
    if a.ndim == 3 and a.shape[0] == 3 and a.shape[-1] != 3:
        a = a.transpose(1, 2, 0)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0, 1) * 255).round().astype(np.uint8)
    return np.ascontiguousarray(a.copy())


def draw_instances(
    image,
    boxes,
    labels,
    masks=None,
    part_masks=None,
    states=None,
    scores=None,
    mask_thresh: float = 0.5,
    state_thresh: float = 0.5,
    alpha: float = 0.45,
) -> np.ndarray:
    """Draw instances on a copy of ``image`` (:func:`augment.overlay.draw_instances` on tensors).

    Args:
        image: (3, H, W) float in [0, 1] or uint8, or (H, W, 3) uint8 RGB.
        boxes: (N, 4) xyxy pixels; labels: (N,) category ids (1 car, 2 car_uncommon, 3 person).
        masks, part_masks: (N, H, W) or (N, 1, H, W), binary or probabilities (``mask_thresh``).
        states: (N, 12) in [0, 1]; shown for car_uncommon instances. scores: (N,) shown when given.

    Returns:
        (H, W, 3) uint8 RGB.
    """

    def binary(m):
        if m is None:
            return None
        m = _np(m)
        if m.ndim == 4:
            m = m[:, 0]
        return m >= mask_thresh if m.dtype != np.uint8 else m > 0

    return overlay.draw_instances(
        to_uint8_rgb(image),
        _np(boxes).reshape(-1, 4),
        _np(labels).reshape(-1),
        masks=binary(masks),
        part_masks=binary(part_masks),
        states=None if states is None else _np(states),
        scores=None if scores is None else _np(scores).reshape(-1),
        state_thresh=state_thresh,
        alpha=alpha,
    )


def draw_target(image, target: dict) -> np.ndarray:
    """Ground-truth overlay of one target in the DataModule contract."""
    return draw_instances(
        image, target["boxes"], target["labels"], target.get("masks"), target.get("part_masks"), target.get("states")
    )


def draw_prediction(image, pred: dict, score_thresh: float = 0.5) -> np.ndarray:
    """Overlay of the network's output for one image, detections with score >= ``score_thresh``."""
    keep = _np(pred["scores"]) >= score_thresh

    def sel(k):
        return _np(pred[k])[keep] if k in pred else None

    return draw_instances(
        image, sel("boxes"), sel("labels"), sel("masks"), sel("part_masks"), sel("states"), sel("scores")
    )


def draw_vhi_prediction(
    image,
    pred: dict,
    score_thresh: float = 0.5,
    pair_thresh: float = 0.3,
    labels: Sequence[str] = INTERACTION_LABELS,
    parts: Sequence[str] = MOVABLE_PARTS,
) -> np.ndarray:
    """Overlay of the VHI network's output: detections with score >= ``score_thresh`` (people with their
    skeleton) and a link per detected pair (``pred["vhi"]``) whose top score is >= ``pair_thresh``,
    captioned with its description ("get_out door_fl 0.62")."""
    keep = _np(pred["scores"]) >= score_thresh

    def sel(k):
        return _np(pred[k])[keep] if k in pred else None

    def binary(m):
        return None if m is None else (m[:, 0] if m.ndim == 4 else m) >= 0.5

    labs = sel("labels")
    kps = sel("keypoints")
    people = None if kps is None else [k if b == CATEGORY_PERSON else None for k, b in zip(kps, labs, strict=True)]
    img = overlay.draw_instances(
        to_uint8_rgb(image),
        sel("boxes").reshape(-1, 4),
        labs.reshape(-1),
        masks=binary(sel("masks")),
        part_masks=binary(sel("part_masks")),
        states=sel("states"),
        scores=sel("scores"),
        keypoints=people,
    )
    pairs = pred.get("vhi")
    if not pairs or len(pairs["scores"]) == 0:
        return img
    scores = _np(pairs["scores"])
    top, cls = scores.max(1), scores.argmax(1)
    show = np.where(top >= pair_thresh)[0]
    captions = [f"{labels[cls[k]]} {parts[int(_np(pairs['parts'])[k])]} {top[k]:.2f}" for k in show]
    return overlay.draw_links(img, _np(pairs["person_boxes"])[show], _np(pairs["vehicle_boxes"])[show], captions)
