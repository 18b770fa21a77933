"""Semantic parts: head- and taillights recoloured as lit lamps with a glow (paper: "yellow or red
flashing effects").

A lit lamp keeps the texture of the source pixels (its luminance modulates the lamp colour), its core is
pushed towards a saturated hot colour, and a soft halo of the lamp colour is screen-blended around it, so
the lamp reads as emitting light rather than painted. Light *events* set state items
(``augment.vocab.STATE_ITEMS``):

* ``turn_left`` / ``turn_right``: amber on the head- and taillight of that side
  (``headlight_<side>_turn`` + ``taillight_<side>_turn``);
* ``stop``: red on both taillights (``taillight_stop``);
* ``hazard``: amber on all four lamps (``alarm``).
"""

from __future__ import annotations

import cv2
import numpy as np

from augment.shading import LUMA
from augment.vocab import LIGHT_STATE_PARTS

LIGHT_EVENTS: dict[str, tuple[str, ...]] = {
    "turn_left": ("headlight_left_turn", "taillight_left_turn"),
    "turn_right": ("headlight_right_turn", "taillight_right_turn"),
    "stop": ("taillight_stop",),
    "hazard": ("alarm",),
}

AMBER = np.array([255.0, 150.0, 20.0], dtype=np.float32)
RED = np.array([255.0, 30.0, 24.0], dtype=np.float32)


def lamp_colours(state_items: list[str] | tuple[str, ...]) -> dict[str, np.ndarray]:
    """Semantic part -> lamp colour (sRGB 0-255) for a set of light state items. Turn/hazard amber wins
    over stop red on a taillight (the flashing signal is what one sees)."""
    colours: dict[str, np.ndarray] = {}
    for item in state_items:
        if item == "taillight_stop":
            for p in LIGHT_STATE_PARTS[item]:
                colours.setdefault(p, RED)
    for item in state_items:
        if item != "taillight_stop":
            for p in LIGHT_STATE_PARTS[item]:
                colours[p] = AMBER
    return colours


def light_lamp(
    image: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    colour: np.ndarray,
    glow_mask: np.ndarray | None = None,
    strength: float = 1.0,
) -> None:
    """Light one lamp in place.

    Args:
        image: (H, W, 3) uint8 RGB, modified in place.
        rows, cols: (N,) the lamp's visible pixels.
        colour: (3,) lamp colour, sRGB 0-255.
        glow_mask: optional (H, W) bool, where the halo may be drawn (False over nearer objects).
        strength: 0..1 scales core and halo.
    """
    if rows.size == 0:
        return
    H, W = image.shape[:2]
    n = rows.size
    radius = float(np.clip(0.6 * np.sqrt(n), 2.0, 40.0))
    pad = int(np.ceil(3 * radius)) + 1
    y0, y1 = max(0, rows.min() - pad), min(H, rows.max() + pad + 1)
    x0, x1 = max(0, cols.min() - pad), min(W, cols.max() + pad + 1)
    win = image[y0:y1, x0:x1].astype(np.float32) / 255.0
    lamp = np.zeros(win.shape[:2], dtype=np.float32)
    lamp[rows - y0, cols - x0] = 1.0
    c = colour.astype(np.float32) / 255.0
    # Core: lamp colour modulated by the source luminance (keeps reflector texture), brightened to a hot
    # centre by a blurred copy of the lamp mask.
    lum = (win @ LUMA)[..., None]
    core_w = cv2.GaussianBlur(lamp, (0, 0), sigmaX=max(0.8, radius / 4))[..., None]
    hot = np.clip(c * (0.65 + 0.6 * lum) + 0.35 * core_w * (1.0 - c), 0.0, 1.0)
    a = (0.9 * strength) * lamp[..., None]
    out = win * (1 - a) + hot * a
    # Halo: screen blend of the colour weighted by a wide blur of the lamp.
    halo = cv2.GaussianBlur(lamp, (0, 0), sigmaX=radius)[..., None]
    halo = np.clip(halo * 1.6 * strength, 0.0, 0.85)
    if glow_mask is not None:
        halo = halo * glow_mask[y0:y1, x0:x1, None]
    out = 1.0 - (1.0 - out) * (1.0 - halo * c)
    image[y0:y1, x0:x1] = np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
