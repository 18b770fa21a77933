"""Sensor grain of the source image, put back into the pixels an edit synthesised.

A photograph (and the synthetic world's renders) carries sensor noise in every pixel. What an edit
writes carries little of it: the reverse side is shaded and the body opening filled with a constant, so
both are smooth, and the warped outer side is resampled, which averages part of the noise away. A network
trained on such edits can find the edited part by its smoothness, a cue that no real opened part has.

:func:`estimate_grain` measures the image's noise per channel and brightness from its high-pass residual
over flat areas; :func:`add_grain` tops a written region's residual up to that level with noise of the
same strength in every channel (luminance-like, as JPEG's subsampled chroma leaves it).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from augment.shading import LUMA

#: Brightness bins (of the blurred gray level, 0-255) the noise level is measured in.
BINS = 8
#: A bin needs this many flat pixels to be measured; others take the nearest measured bin's level.
MIN_BIN_PIXELS = 100
#: Std of the residual ``x - GaussianBlur(x, 1)`` of white noise of unit std (the filter's gain).
_RESIDUAL_GAIN = float(np.sqrt(1.0 - 2.0 / (2 * np.pi) + 1.0 / (4 * np.pi)))
_MAD = 1.4826  # std of a normal distribution per median absolute deviation


def _residual(x: np.ndarray) -> np.ndarray:
    """High-pass residual of a float32 (h, w) or (h, w, c) array: x minus its Gaussian blur (sigma 1)."""
    return x - cv2.GaussianBlur(x, (0, 0), sigmaX=1.0, borderType=cv2.BORDER_REFLECT)


@dataclass(frozen=True)
class Grain:
    """Noise std (sRGB levels) per brightness bin (``BINS``) and channel: ``sigma`` (BINS, 3)."""

    sigma: np.ndarray

    def at(self, level: float) -> np.ndarray:
        """(3,) noise std at a gray level (0-255)."""
        b = int(np.clip(level * BINS / 256.0, 0, BINS - 1))
        return self.sigma[b]


#: The measurement reads a grid of tiles (``TILES`` rows x columns of ``TILE`` pixels, spread evenly
#: over the image) with ``_MARGIN`` pixels around each for the filters: noise is the same everywhere, so a
#: twelfth of a 846x677 image (80 tiles, 46 000 pixels), spread over all of it so that its dark and bright
#: parts count, measures it as well as the whole at a fraction of the cost.
TILES = (8, 10)
TILE = 24
_MARGIN = 4


def _tile_mosaic(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mosaic, core): the grid's tiles with their margins side by side, and where the tiles' cores are
    (the filters' reach across two tiles stays within the margins). A small image is its own mosaic."""
    H, W = image.shape[:2]
    size = TILE + 2 * _MARGIN
    ny, nx = TILES
    if ny * size > H or nx * size > W:
        core = np.zeros((H, W), dtype=bool)
        core[_MARGIN : H - _MARGIN, _MARGIN : W - _MARGIN] = True
        return image, core
    ys = np.linspace(0, H - size, ny).astype(int)
    xs = np.linspace(0, W - size, nx).astype(int)
    mosaic = np.concatenate(
        [np.concatenate([image[y : y + size, x : x + size] for x in xs], axis=1) for y in ys], axis=0
    )
    one = np.zeros((size, size), dtype=bool)
    one[_MARGIN:-_MARGIN, _MARGIN:-_MARGIN] = True
    return mosaic, np.tile(one, (ny, nx))


def estimate_grain(image: np.ndarray) -> Grain:
    """Noise level of a (H, W, 3) uint8 image, per brightness bin and channel.

    The residual of a sigma-1 Gaussian high-pass is measured by its median absolute deviation over the
    flattest half of the pixels (lowest gradient of the blurred image, so that edges and texture do not
    count as noise) and divided by the filter's gain for white noise. The pixels are those of a grid of
    tiles (``TILES``, ``TILE``). Bins with fewer than ``MIN_BIN_PIXELS`` flat pixels take the nearest
    measured bin's level; an image with no measurable bin (tiny or constant) has no grain.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"estimate_grain: expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    mosaic, core = _tile_mosaic(image)
    res = np.abs(_residual(mosaic.astype(np.float32)))
    gray = cv2.GaussianBlur(cv2.cvtColor(mosaic, cv2.COLOR_RGB2GRAY).astype(np.float32), (0, 0), sigmaX=1.0)
    grad = np.abs(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)) + np.abs(cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3))
    # Clipped pixels (black or saturated) show no noise: leave them out.
    use = core & (gray > 2.0) & (gray < 253.0)
    if not use.any():
        return Grain(sigma=np.zeros((BINS, 3), dtype=np.float32))
    flat = use & (grad <= np.median(grad[use]))
    bins = np.clip((gray[flat] * BINS / 256.0).astype(np.int32), 0, BINS - 1)
    r_flat = res[flat]
    sigma = np.full((BINS, 3), np.nan, dtype=np.float32)
    for b in range(BINS):
        r = r_flat[bins == b]
        if r.shape[0] >= MIN_BIN_PIXELS:
            sigma[b] = _MAD * np.median(r, axis=0) / _RESIDUAL_GAIN
    measured = np.nonzero(~np.isnan(sigma[:, 0]))[0]
    if measured.size == 0:
        return Grain(sigma=np.zeros((BINS, 3), dtype=np.float32))
    for b in range(BINS):
        if np.isnan(sigma[b, 0]):
            sigma[b] = sigma[measured[np.argmin(np.abs(measured - b))]]
    return Grain(sigma=sigma)


def add_grain(layer: np.ndarray, region: np.ndarray, grain: Grain, rng: np.random.Generator) -> None:
    """Top up the noise of ``layer``'s pixels in ``region`` to the image's level, in place.

    Args:
        layer: (h, w, 3) float32 colours (0-255), modified in place.
        region: (h, w) bool, the pixels one kind of synthesis wrote (one level of noise is added to all).
        grain: the source image's noise (:func:`estimate_grain`).
        rng: the generator of the noise draws (``edit_scene`` gives the grain a stream of its own).

    The region's own noise is measured like the image's (:func:`region_noise`) and only the missing
    variance is added: std ``sqrt(max(target^2 - own^2, 0))`` per channel, ``target`` the image's level at
    the region's median gray level. One normal draw per pixel serves all three channels.
    """
    rows, cols = np.nonzero(region)
    n = rows.size
    if n == 0:
        return
    vals = layer[rows, cols]
    level = float(np.median(vals @ LUMA))
    target = grain.at(level)
    if not np.any(target > 0):
        return
    measured = region_noise(layer, region)
    own = np.zeros(3) if measured is None else measured.astype(np.float64)
    add = np.sqrt(np.maximum(target.astype(np.float64) ** 2 - own**2, 0.0))
    if not np.any(add > 0):
        return
    z = rng.standard_normal(n)
    layer[rows, cols] = vals + (z[:, None] * add[None, :]).astype(np.float32)


def region_noise(x: np.ndarray, region: np.ndarray) -> np.ndarray | None:
    """Noise std of ``x`` ((h, w) or (h, w, c), any dtype) over ``region``'s pixels at least two pixels
    from its border, as :func:`estimate_grain` measures it (residual MAD over the gain): a scalar array,
    or one per channel; None when fewer than 30 such pixels are left."""
    rows, cols = np.nonzero(region)
    if rows.size == 0:
        return None
    # within the region's box and the filter's reach around it
    y0, x0 = max(int(rows.min()) - _MARGIN, 0), max(int(cols.min()) - _MARGIN, 0)
    y1, x1 = int(rows.max()) + _MARGIN + 1, int(cols.max()) + _MARGIN + 1
    inner = cv2.erode(region[y0:y1, x0:x1].astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    if inner.sum() < 30:
        return None
    res = np.abs(_residual(x[y0:y1, x0:x1].astype(np.float32)))[inner]
    return _MAD * np.median(res, axis=0) / _RESIDUAL_GAIN
