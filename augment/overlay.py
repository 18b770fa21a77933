"""The one overlay drawer: instances in the style of the paper's Fig. 1 on an RGB image.

Common-state cars green, uncommon-state cars red with their dynamic-part mask blue and the state
description as text, people pink with their COCO-17 skeleton and interaction. Used for network
predictions and targets (``vusnet.visualize``), the augmentation preview (``vusnet-augment``) and the
synthetic world's preview sheet (``datamodules.synthetic.preview``). numpy + OpenCV only.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from augment.vocab import CATEGORY_CAR, CATEGORY_CAR_UNCOMMON, CATEGORY_PERSON, STATE_ITEMS

#: RGB colours by category.
COLOURS = {CATEGORY_CAR: (40, 200, 40), CATEGORY_CAR_UNCOMMON: (230, 30, 30), CATEGORY_PERSON: (255, 105, 180)}
PART_COLOUR = (30, 90, 255)
#: Keypoints visible (v = 2) and hidden behind a car (v = 1).
KEYPOINT_COLOURS = {2: (40, 220, 80), 1: (255, 140, 0)}
#: COCO-17 skeleton (keypoint index pairs).
COCO_SKELETON = (
    (15, 13),
    (13, 11),
    (16, 14),
    (14, 12),
    (11, 12),
    (5, 11),
    (6, 12),
    (5, 6),
    (5, 7),
    (6, 8),
    (7, 9),
    (8, 10),
    (1, 2),
    (0, 1),
    (0, 2),
    (1, 3),
    (2, 4),
    (3, 5),
    (4, 6),
)


def state_text(states, thresh: float = 0.5, items: Sequence[str] = STATE_ITEMS) -> str:
    """Names of the state items at or above ``thresh``, e.g. ``"trunk_lifted, taillight_stop"``."""
    s = np.asarray(states, np.float64).reshape(-1)
    if len(s) != len(items):
        raise ValueError(f"states: expected {len(items)} items ({', '.join(items)}), got {len(s)}")
    return ", ".join(name for name, v in zip(items, s, strict=True) if v >= thresh)


def xywh_to_xyxy(boxes) -> np.ndarray:
    """(N, 4) COCO ``[x, y, w, h]`` -> (N, 4) ``[x0, y0, x1, y1]`` (exclusive right/bottom edges)."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    return np.concatenate([b[:, :2], b[:, :2] + b[:, 2:]], axis=1)


def _blend(img: np.ndarray, mask: np.ndarray, colour, alpha: float) -> None:
    m = np.asarray(mask, bool)
    if m.any():
        img[m] = (img[m] * (1 - alpha) + np.asarray(colour) * alpha).round().astype(np.uint8)


def _text(img: np.ndarray, text: str, x: int, y: int, scale: float, colour) -> None:
    """Text with a dark outline, kept inside the image."""
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x = max(0, min(x, img.shape[1] - tw - 1))
    y = max(th + 1, min(y, img.shape[0] - 2))
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _skeleton(img: np.ndarray, kp: np.ndarray, thickness: int) -> None:
    """(17, 3) COCO keypoints ``[x, y, v]``: limbs between keypoints with v > 0, dots coloured by v."""
    for a, b in COCO_SKELETON:
        if kp[a, 2] > 0 and kp[b, 2] > 0:
            pa = (int(round(kp[a, 0])), int(round(kp[a, 1])))
            pb = (int(round(kp[b, 0])), int(round(kp[b, 1])))
            cv2.line(img, pa, pb, (255, 255, 255), thickness, cv2.LINE_AA)
    for x, y, v in kp:
        if v > 0:
            cv2.circle(
                img, (int(round(x)), int(round(y))), thickness + 1, KEYPOINT_COLOURS.get(int(v), (255, 255, 255)), -1
            )


def draw_instances(
    image: np.ndarray,
    boxes,
    labels,
    masks=None,
    part_masks=None,
    states=None,
    scores=None,
    keypoints=None,
    captions: Sequence[str] | None = None,
    state_thresh: float = 0.5,
    alpha: float = 0.45,
) -> np.ndarray:
    """Draw instances on a copy of ``image``.

    Args:
        image: (H, W, 3) uint8 RGB.
        boxes: (N, 4) ``[x0, y0, x1, y1]`` pixels; labels: (N,) category ids (``augment.vocab``).
        masks, part_masks: (N, H, W) bool (part masks drawn for car_uncommon instances).
        states: (N, 12) in [0, 1], described for car_uncommon instances. scores: (N,) shown when given.
        keypoints: (N, 17, 3) COCO ``[x, y, v]`` or None per instance (people).
        captions: (N,) extra text per instance (a person's interaction), appended to the label text.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    img = np.ascontiguousarray(image.copy())
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    labels = np.asarray(labels).reshape(-1).astype(int)
    n = len(labels)
    if len(boxes) != n:
        raise ValueError(f"boxes: {len(boxes)} rows for {n} labels")
    for name, per in (("masks", masks), ("part_masks", part_masks), ("states", states), ("scores", scores)):
        if per is not None and len(per) != n:
            raise ValueError(f"{name}: {len(per)} entries for {n} labels")
    h = img.shape[0]
    font_scale = max(0.35, h / 900)
    thickness = max(1, h // 300)
    for i in range(n):
        lab = int(labels[i])
        colour = COLOURS.get(lab, (200, 200, 200))
        if masks is not None:
            _blend(img, masks[i], colour, alpha)
        if lab == CATEGORY_CAR_UNCOMMON and part_masks is not None:
            _blend(img, part_masks[i], PART_COLOUR, 0.6)
    for i in range(n):
        lab = int(labels[i])
        colour = COLOURS.get(lab, (200, 200, 200))
        x0, y0, x1, y1 = (int(round(v)) for v in boxes[i])
        cv2.rectangle(img, (x0, y0), (x1, y1), colour, thickness)
        if keypoints is not None and keypoints[i] is not None:
            _skeleton(img, np.asarray(keypoints[i], np.float64).reshape(-1, 3), thickness)
        parts = []
        if scores is not None:
            parts.append(f"{float(scores[i]):.2f}")
        if lab == CATEGORY_CAR_UNCOMMON and states is not None:
            parts.append(state_text(states[i], state_thresh))
        if captions is not None and captions[i]:
            parts.append(captions[i])
        text = " ".join(p for p in parts if p)
        if text:
            _text(img, text, x0 + 2, y0 - 4, font_scale, colour)
    return img


#: The VHI link between a person and the vehicle it interacts with (the paper's Fig. 1: a yellow line).
LINK_COLOUR = (255, 220, 0)


def draw_links(image: np.ndarray, person_boxes, vehicle_boxes, captions: Sequence[str] | None = None) -> np.ndarray:
    """Lines between the box centres of interacting (person, vehicle) pairs on a copy of ``image``
    ((H, W, 3) uint8 RGB); ``captions`` (P,) (e.g. "get_out door_fl 0.62") written at the line's middle."""
    img = np.ascontiguousarray(image.copy())
    person_boxes = np.asarray(person_boxes, np.float64).reshape(-1, 4)
    vehicle_boxes = np.asarray(vehicle_boxes, np.float64).reshape(-1, 4)
    thickness = max(1, img.shape[0] // 300)
    font_scale = max(0.35, img.shape[0] / 900)
    for k, (p, v) in enumerate(zip(person_boxes, vehicle_boxes, strict=True)):
        a = (int(round((p[0] + p[2]) / 2)), int(round((p[1] + p[3]) / 2)))
        b = (int(round((v[0] + v[2]) / 2)), int(round((v[1] + v[3]) / 2)))
        cv2.line(img, a, b, LINK_COLOUR, thickness + 1, cv2.LINE_AA)
        for c in (a, b):
            cv2.circle(img, c, thickness + 2, LINK_COLOUR, -1)
        if captions is not None and captions[k]:
            _text(img, captions[k], (a[0] + b[0]) // 2, (a[1] + b[1]) // 2, font_scale, LINK_COLOUR)
    return img
