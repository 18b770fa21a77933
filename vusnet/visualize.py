"""Overlays in the style of the paper's Fig. 1: common-state cars green, uncommon-state cars red with the
dynamic-part mask blue and the state description as text.

Pure drawing on numpy arrays; callers pass an image (3, H, W) float in [0, 1] (a network input) or
(H, W, 3) uint8 RGB, and per-instance arrays in that image's pixels.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

from augment.vocab import CATEGORY_CAR, CATEGORY_CAR_UNCOMMON, CATEGORY_PERSON, STATE_ITEMS

#: RGB colours.
COLOURS = {CATEGORY_CAR: (40, 200, 40), CATEGORY_CAR_UNCOMMON: (230, 30, 30), CATEGORY_PERSON: (255, 105, 180)}
PART_COLOUR = (30, 90, 255)


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def to_uint8_rgb(image) -> np.ndarray:
    """(3, H, W) float in [0, 1] or (H, W, 3) uint8 -> contiguous (H, W, 3) uint8 RGB copy."""
    a = _np(image)
    if a.ndim == 3 and a.shape[0] == 3 and a.shape[-1] != 3:
        a = a.transpose(1, 2, 0)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0, 1) * 255).round().astype(np.uint8)
    return np.ascontiguousarray(a.copy())


def state_text(states, thresh: float = 0.5, items: Sequence[str] = STATE_ITEMS) -> str:
    """Names of the state items at or above ``thresh``, e.g. ``"trunk_lifted, taillight_stop"``."""
    s = _np(states).reshape(-1)
    return ", ".join(name for name, v in zip(items, s, strict=True) if v >= thresh)


def _blend(img: np.ndarray, mask: np.ndarray, colour, alpha: float) -> None:
    m = mask.astype(bool)
    if m.any():
        img[m] = (img[m] * (1 - alpha) + np.asarray(colour) * alpha).round().astype(np.uint8)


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
    """Draw instances on a copy of ``image``.

    Args:
        image: (3, H, W) float in [0, 1] or (H, W, 3) uint8 RGB.
        boxes: (N, 4) xyxy pixels; labels: (N,) category ids (1 car, 2 car_uncommon, 3 person).
        masks, part_masks: (N, H, W) or (N, 1, H, W), binary or probabilities (``mask_thresh``).
        states: (N, 12) in [0, 1]; shown for car_uncommon instances. scores: (N,) shown when given.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    img = to_uint8_rgb(image)
    boxes = _np(boxes).reshape(-1, 4)
    labels = _np(labels).reshape(-1).astype(int)

    def binary(m):
        if m is None:
            return None
        m = _np(m)
        if m.ndim == 4:
            m = m[:, 0]
        return m >= mask_thresh if m.dtype != np.uint8 else m > 0

    masks, part_masks = binary(masks), binary(part_masks)
    states = None if states is None else _np(states)
    scores = None if scores is None else _np(scores).reshape(-1)
    h = img.shape[0]
    font_scale = max(0.35, h / 900)
    for i, (box, lab) in enumerate(zip(boxes, labels, strict=True)):
        colour = COLOURS.get(int(lab), (200, 200, 200))
        if masks is not None and i < len(masks):
            _blend(img, masks[i], colour, alpha)
        if lab == CATEGORY_CAR_UNCOMMON and part_masks is not None and i < len(part_masks):
            _blend(img, part_masks[i], PART_COLOUR, 0.6)
        x0, y0, x1, y1 = (int(round(v)) for v in box)
        cv2.rectangle(img, (x0, y0), (x1, y1), colour, max(1, h // 300))
        text = ""
        if scores is not None:
            text = f"{scores[i]:.2f}"
        if lab == CATEGORY_CAR_UNCOMMON and states is not None and i < len(states):
            desc = state_text(states[i], state_thresh)
            text = f"{text} {desc}".strip()
        if text:
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)
            tx = max(0, min(x0 + 2, img.shape[1] - tw - 1))  # keep the description inside the image
            cv2.putText(
                img, text, (tx, max(y0 - 4, th + 1)), cv2.FONT_HERSHEY_SIMPLEX, font_scale, colour, 1, cv2.LINE_AA
            )
    return img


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
