"""An independent reference for the rasteriser: brute-force Moller-Trumbore ray casting in numpy.

Every pixel centre's ray is tested against every triangle (no bounding boxes, no shared code with
augment.raster), so it is slow and only used on small images.
"""

from __future__ import annotations

import numpy as np


def raycast(
    vertices_cam: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    near: float = 0.05,
    chunk: int = 256,
) -> tuple[np.ndarray, np.ndarray]:
    """(depth (H, W) float64 camera z, inf where empty; face_id (H, W) int64, -1 where empty)."""
    cols, rows = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack([cols.ravel(), rows.ravel(), np.ones(cols.size)], axis=1)
    d = pix @ np.linalg.inv(K).T  # (N, 3) rays with z = 1, origin at the camera centre
    best_t = np.full(d.shape[0], np.inf)
    best_f = np.full(d.shape[0], -1, dtype=np.int64)
    tri = vertices_cam[faces]  # (F, 3, 3)
    for s in range(0, len(tri), chunk):
        v0, v1, v2 = tri[s : s + chunk, 0], tri[s : s + chunk, 1], tri[s : s + chunk, 2]
        e1, e2 = v1 - v0, v2 - v0  # (C, 3)
        p = np.cross(d[:, None, :], e2[None])  # (N, C, 3)
        det = np.einsum("ncx,cx->nc", p, e1)
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = -v0  # ray origin (0, 0, 0) minus v0
        u = np.einsum("cx,ncx->nc", tvec, p) * inv
        q = np.cross(tvec, e1)  # (C, 3)
        v = np.einsum("nx,cx->nc", d, q) * inv
        t = np.einsum("cx,cx->c", e2, q)[None] * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= near)
        t = np.where(hit, t, np.inf)
        j = np.argmin(t, axis=1)
        tj = t[np.arange(t.shape[0]), j]
        better = tj < best_t
        best_t[better] = tj[better]
        best_f[better] = s + j[better]
    return best_t.reshape(height, width), best_f.reshape(height, width)
