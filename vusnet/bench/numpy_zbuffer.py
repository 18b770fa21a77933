"""A vectorised numpy z-buffer: the baseline the numba rasteriser is measured against.

All (face, pixel) candidates inside each face's screen bounding box are generated at once, tested with
edge functions, and resolved per pixel by sorting on depth. Same sampling rule as augment.raster
(pixel centres at integer coordinates, faces with a vertex behind ``near`` dropped).
"""

from __future__ import annotations

import numpy as np


def numpy_zbuffer(
    vertices_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, height: int, width: int, near: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """(depth (H, W) float64 inf-empty, face_id (H, W) int64 -1-empty)."""
    P = vertices_cam @ K.T
    z = vertices_cam[:, 2]
    uv = P[:, :2] / np.where(z > 0, z, 1.0)[:, None]
    tri_z = z[faces]
    keep = np.all(tri_z >= near, axis=1)
    fid = np.nonzero(keep)[0]
    tri = uv[faces[fid]]  # (F, 3, 2)
    tz = tri_z[fid]
    lo = np.clip(np.ceil(tri.min(axis=1)), 0, [width - 1, height - 1]).astype(np.int64)
    hi = np.clip(np.floor(tri.max(axis=1)), -1, [width - 1, height - 1]).astype(np.int64)
    nx = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    ny = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    inside_img = (
        (tri.max(axis=1) >= 0).all(axis=1)
        & (tri.min(axis=1)[:, 0] <= width - 1)
        & (tri.min(axis=1)[:, 1] <= height - 1)
    )
    n = np.where(inside_img, nx * ny, 0)
    total = int(n.sum())
    depth = np.full(height * width, np.inf)
    face_id = np.full(height * width, -1, dtype=np.int64)
    if total == 0:
        return depth.reshape(height, width), face_id.reshape(height, width)
    owner = np.repeat(np.arange(len(fid)), n)
    start = np.cumsum(n) - n
    local = np.arange(total) - start[owner]
    px = lo[owner, 0] + local % nx[owner]
    py = lo[owner, 1] + local // nx[owner]
    a, b, c = tri[owner, 0], tri[owner, 1], tri[owner, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    w0 = (b[:, 0] - px) * (c[:, 1] - py) - (b[:, 1] - py) * (c[:, 0] - px)
    w1 = (c[:, 0] - px) * (a[:, 1] - py) - (c[:, 1] - py) * (a[:, 0] - px)
    w2 = area - w0 - w1
    sgn = np.sign(area)
    ok = (area != 0) & (w0 * sgn >= 0) & (w1 * sgn >= 0) & (w2 * sgn >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        l0, l1, l2 = w0 / area, w1 / area, w2 / area
        zz = 1.0 / (l0 / tz[owner, 0] + l1 / tz[owner, 1] + l2 / tz[owner, 2])  # perspective-correct depth
    ok &= np.isfinite(zz)
    pix = (py * width + px)[ok]
    zz = zz[ok]
    fo = fid[owner[ok]]
    order = np.lexsort((zz, pix))
    pix, zz, fo = pix[order], zz[order], fo[order]
    first = np.ones(len(pix), dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    depth[pix[first]] = zz[first]
    face_id[pix[first]] = fo[first]
    return depth.reshape(height, width), face_id.reshape(height, width)
