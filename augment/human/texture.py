"""A procedural texture database for the body: clothing patterns with per-region colours, skin, hair.

A texture is a (T, T, 3) float32 *linear* albedo image over the body's UV atlas (row 0 = v 1). Regions
come from the asset's ``uv_region`` atlas (:data:`augment.human.asset.REGIONS`): skin and eyes get a skin
tone / eye colour, hair a hair colour with strand noise, the upper and lower garments a pattern drawn from
``PATTERNS`` with two colours, shoes a dark leather/canvas tone. Patterns are drawn in UV space, so
stripes follow the atlas islands (as printed cloth does on a sewn garment's pieces).
"""

from __future__ import annotations

import cv2
import numpy as np

from augment.human.asset import REGION_INDEX
from augment.human.body import BodyModel
from augment.shading import srgb_to_linear

PATTERNS: tuple[str, ...] = ("solid", "stripes", "checks", "noise")

# Palettes as sRGB values in [0, 1], converted to linear albedo with the sRGB curve (augment.shading).
_SKIN_SRGB = np.array(
    [
        [0.96, 0.80, 0.69],
        [0.90, 0.72, 0.58],
        [0.80, 0.60, 0.46],
        [0.66, 0.47, 0.34],
        [0.50, 0.34, 0.24],
        [0.36, 0.24, 0.17],
    ]
)
_HAIR_SRGB = np.array(
    [
        [0.08, 0.06, 0.05],
        [0.20, 0.13, 0.08],
        [0.38, 0.25, 0.14],
        [0.70, 0.56, 0.34],
        [0.55, 0.53, 0.50],
        [0.45, 0.20, 0.10],
    ]
)
_CLOTH_SRGB = np.array(
    [
        [0.10, 0.12, 0.20],
        [0.85, 0.85, 0.82],
        [0.15, 0.15, 0.15],
        [0.60, 0.10, 0.10],
        [0.20, 0.35, 0.60],
        [0.30, 0.45, 0.25],
        [0.75, 0.65, 0.45],
        [0.45, 0.45, 0.48],
        [0.90, 0.75, 0.20],
        [0.55, 0.30, 0.50],
        [0.25, 0.30, 0.40],
        [0.95, 0.55, 0.45],
    ]
)
_SHOE_SRGB = np.array([[0.08, 0.08, 0.08], [0.30, 0.20, 0.12], [0.85, 0.85, 0.85], [0.20, 0.22, 0.30]])


def _lin(c: np.ndarray) -> np.ndarray:
    return srgb_to_linear(np.clip(c, 0, 1) * 255.0)


def _pattern(kind: str, size: int, rng: np.random.Generator, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(size, size, 3) pattern of colours ``a``/``b`` in UV space."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    if kind == "solid":
        t = np.zeros((size, size), np.float32)
    elif kind == "stripes":
        freq = rng.uniform(12, 40)
        ang = rng.choice([0.0, np.pi / 2, rng.uniform(0, np.pi)])
        s = np.sin(2 * np.pi * freq * (xx * np.cos(ang) + yy * np.sin(ang)))
        t = (s > rng.uniform(-0.4, 0.4)).astype(np.float32)
    elif kind == "checks":
        freq = rng.uniform(10, 30)
        t = ((np.floor(xx * freq) + np.floor(yy * freq)) % 2).astype(np.float32)
    elif kind == "noise":
        cells = int(rng.integers(8, 32))
        small = rng.uniform(0, 1, (cells, cells)).astype(np.float32)
        t = cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)
        t = np.clip((t - t.min()) / max(float(np.ptp(t)), 1e-6), 0, 1)
    else:
        raise ValueError(f"unknown pattern {kind!r}; expected one of {PATTERNS}")
    return a[None, None] * (1 - t[..., None]) + b[None, None] * t[..., None]


def sample_texture(body: BodyModel, rng: np.random.Generator, size: int = 256) -> tuple[np.ndarray, dict]:
    """Draw one texture from the database.

    Returns:
        ``texture`` (size, size, 3) float32 linear albedo (row 0 = v 1) and a ``description`` dict
        (pattern names and colours, for logging).
    """
    atlas = body.uv_region
    step = max(1, atlas.shape[0] // size)
    region = (
        cv2.resize(atlas, (size, size), interpolation=cv2.INTER_NEAREST)
        if step > 1 or atlas.shape[0] != size
        else atlas
    )
    skin = _lin(_SKIN_SRGB[rng.integers(len(_SKIN_SRGB))] * rng.uniform(0.92, 1.05))
    hair = _lin(_HAIR_SRGB[rng.integers(len(_HAIR_SRGB))] * rng.uniform(0.9, 1.1))
    tex = np.empty((size, size, 3), np.float32)
    tex[:] = skin
    desc = {"skin": skin.tolist(), "hair": hair.tolist()}
    for name in ("upper", "lower"):
        kind = PATTERNS[int(rng.integers(len(PATTERNS)))]
        ia, ib = rng.choice(len(_CLOTH_SRGB), 2, replace=False)
        a = _lin(_CLOTH_SRGB[ia] * rng.uniform(0.85, 1.1))
        b = _lin(_CLOTH_SRGB[ib] * rng.uniform(0.85, 1.1))
        pat = _pattern(kind, size, rng, a, b)
        m = region == REGION_INDEX[name]
        tex[m] = pat[m]
        desc[name] = kind
    # Hair: base colour with fine strand-like noise.
    noise = cv2.GaussianBlur(rng.uniform(0.75, 1.15, (size, size)).astype(np.float32), (0, 0), 0.8)
    m = region == REGION_INDEX["hair"]
    tex[m] = hair[None] * noise[m][:, None]
    tex[region == REGION_INDEX["shoes"]] = _lin(_SHOE_SRGB[rng.integers(len(_SHOE_SRGB))])
    tex[region == REGION_INDEX["eyes"]] = _lin(np.array([0.15, 0.12, 0.10]))
    return np.clip(tex, 0, 1), desc
