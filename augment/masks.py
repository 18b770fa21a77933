"""Boxes of boolean masks, shared by every producer of labels (edits, the synthetic world, datasets)."""

from __future__ import annotations

import numpy as np


def bbox_from_mask(mask: np.ndarray) -> tuple[float, float, float, float]:
    """Tight (x, y, w, h) of a bool mask in pixel-square units; zeros when empty.

    Pixel edges: a one-pixel mask at column c has x = c and w = 1, so ``x + w`` is the right edge.
    """
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return (0.0, 0.0, 0.0, 0.0)
    cols = np.flatnonzero(mask[rows[0] : rows[-1] + 1].any(axis=0))  # only the rows that hold the mask
    return (float(cols[0]), float(rows[0]), float(cols[-1] - cols[0] + 1), float(rows[-1] - rows[0] + 1))
