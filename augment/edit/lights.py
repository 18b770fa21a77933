"""Semantic parts: head- and taillights switched on (paper: "yellow or red flashing effects").

A lit lamp emits light: in linear radiance (sRGB level 255 = 1) the lamp's pixels get an emission of the
lamp colour added to what they reflect, and the camera clips what exceeds its white. So the reflector's
texture shows where a channel stays below white, the lamp's own channel saturates, and a bright amber
lamp reads pale yellow with a white-hot core, as a photographed lamp does; a small bloom of the emission
(a Gaussian of the lens, its width a fixed fraction of the image's) spills onto the pixels around it. The
emission's strength is drawn per light event (``EditConfig.lamp_emission``). Light *events* set state
items (``augment.vocab.STATE_ITEMS``):

* ``turn_left`` / ``turn_right``: amber on the head- and taillight of that side
  (``headlight_<side>_turn`` + ``taillight_<side>_turn``);
* ``stop``: red on both taillights (``taillight_stop``);
* ``hazard``: amber on all four lamps (``alarm``).
"""

from __future__ import annotations

import cv2
import numpy as np

from augment.shading import linear_to_srgb, srgb_to_linear
from augment.vocab import LIGHT_STATE_PARTS

LIGHT_EVENTS: dict[str, tuple[str, ...]] = {
    "turn_left": ("headlight_left_turn", "taillight_left_turn"),
    "turn_right": ("headlight_right_turn", "taillight_right_turn"),
    "stop": ("taillight_stop",),
    "hazard": ("alarm",),
}

#: Lamp colours as linear RGB of unit peak: signal amber (sRGB (255, 170, 48) unclipped) and red ((255, 56,
#: 39)). Chosen by eye for the hue of photographed lamps, not measured from one.
AMBER = np.array([1.0, 0.40, 0.03], dtype=np.float32)
RED = np.array([1.0, 0.04, 0.02], dtype=np.float32)
#: The bloom: this fraction of the emission, spread by a Gaussian of ``BLOOM_SIGMA`` image widths.
BLOOM_GAIN = 0.25
BLOOM_SIGMA = 1.0 / 500.0


def lamp_colours(state_items: list[str] | tuple[str, ...]) -> dict[str, np.ndarray]:
    """Semantic part -> lamp colour (linear RGB, unit peak) for a set of light state items. Turn/hazard amber wins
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
    emission: float,
    glow_mask: np.ndarray | None = None,
    image_width: int | None = None,
) -> None:
    """Light one lamp in place: add its emission in linear radiance, bloom included, and clip.

    Args:
        image: (H, W, 3) uint8 RGB, modified in place (a window of the full image is fine: give
            ``image_width``).
        rows, cols: (N,) the lamp's visible pixels.
        colour: (3,) lamp colour, linear RGB of unit peak (:data:`AMBER`, :data:`RED`).
        emission: the lamp's radiance at its colour's peak channel, in units of the sRGB white (> 0).
        glow_mask: optional (H, W) bool, where the bloom may be drawn (False over nearer objects).
        image_width: width of the whole image, which sets the bloom's width (default ``image``'s).
    """
    if rows.size == 0:
        return
    if not (np.isfinite(emission) and emission > 0):
        raise ValueError(f"light_lamp: emission must be a positive number, got {emission!r}")
    H, W = image.shape[:2]
    sigma = max(1.0, BLOOM_SIGMA * float(image_width or W))
    pad = int(np.ceil(3 * sigma)) + 1
    y0, y1 = max(0, int(rows.min()) - pad), min(H, int(rows.max()) + pad + 1)
    x0, x1 = max(0, int(cols.min()) - pad), min(W, int(cols.max()) + pad + 1)
    win = srgb_to_linear(image[y0:y1, x0:x1])
    lamp = np.zeros(win.shape[:2], dtype=np.float32)
    lamp[rows - y0, cols - x0] = 1.0
    emit = (float(emission) * np.asarray(colour, np.float32))[None, None, :]
    bloom = cv2.GaussianBlur(lamp, (0, 0), sigmaX=sigma)[..., None] * BLOOM_GAIN
    if glow_mask is not None:
        bloom = bloom * glow_mask[y0:y1, x0:x1, None]
    out = win + (lamp[..., None] + bloom) * emit
    image[y0:y1, x0:x1] = linear_to_srgb(out)
