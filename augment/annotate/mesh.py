"""Mesh helpers for part annotation: per-face geometry, surface samples, visibility, boundaries, hulls.

All arrays are in whatever frame the vertices are given in (metres). Face orientation of ApolloCar3D
meshes is inconsistent (glass and many panels are wound either way), so nothing here trusts the sign of a
face normal; callers orient normals themselves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter, minimum_filter

from augment.raster import rasterize


def face_geometry(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-face centroid (F, 3), unit normal (F, 3) (winding order, zero for degenerate faces), area (F,)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 1e-15)
    return tri.mean(axis=1), normals, 0.5 * norm


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform surface samples: points (count, 3) float64 and their face index (count,) int64.

    Deterministic for a given ``seed`` (own ``np.random.Generator``).
    """
    rng = np.random.default_rng(seed)
    _, _, area = face_geometry(vertices, faces)
    total = area.sum()
    if total <= 0:
        raise ValueError("mesh has zero surface area")
    face = rng.choice(len(faces), size=count, p=area / total)
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    tri = vertices[faces[face]]
    pts = (1 - r1)[:, None] * tri[:, 0] + (r1 * (1 - r2))[:, None] * tri[:, 1] + (r1 * r2)[:, None] * tri[:, 2]
    return pts, face


def _look_at(eye: np.ndarray, target: np.ndarray, down: np.ndarray) -> np.ndarray:
    """(3, 3) rows = camera x (right), y (down), z (forward) axes for a camera at ``eye``."""
    z = target - eye
    z = z / np.linalg.norm(z)
    y = down - np.dot(down, z) * z
    if np.linalg.norm(y) < 1e-6:  # looking along ``down``: any perpendicular works
        y = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    y = y / np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z])


def view_camera(
    direction: np.ndarray, down: np.ndarray, radius: float, size: int, distance: float = 40.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A far, narrow camera looking at the origin from ``direction``, framing a sphere of ``radius``.

    Returns ``R`` (3, 3) (rows: camera axes in the input frame), ``eye`` (3,) and ``K`` (3, 3) for a
    ``size`` x ``size`` image. Camera frame: x right, y down, z forward (``augment.camera``).
    """
    d = np.asarray(direction, dtype=np.float64)
    eye = d / np.linalg.norm(d) * distance
    R = _look_at(eye, np.zeros(3), np.asarray(down, dtype=np.float64))
    f = 0.5 * size * distance / radius
    K = np.array([[f, 0.0, (size - 1) / 2], [0.0, f, (size - 1) / 2], [0.0, 0.0, 1.0]])
    return R, eye, K


def visible_faces(vertices: np.ndarray, faces: np.ndarray, directions: np.ndarray, size: int = 256) -> np.ndarray:
    """(F,) int32 number of views (of ``directions`` (D, 3), looking at the origin) in which a face is seen."""
    radius = float(np.linalg.norm(vertices, axis=1).max()) * 1.02
    counts = np.zeros(len(faces), dtype=np.int32)
    for d in directions:
        down = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        R, eye, K = view_camera(d, down, radius, size)
        r = rasterize((vertices - eye) @ R.T, faces, K, size, size)
        seen = np.unique(r.face_id[r.face_id >= 0])
        counts[seen] += 1
    return counts


def sphere_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread over the sphere (Fibonacci lattice; deterministic)."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


def edge_faces(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges and their faces: ``edges`` (3F, 2) sorted vertex pairs, ``face`` (3F,) owner."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.sort(e, axis=1), np.tile(np.arange(len(faces)), 3)


def boundary_edges(faces: np.ndarray, selected: np.ndarray) -> np.ndarray:
    """(B, 2) vertex pairs of the edges of the selected faces that border no other selected face.

    ``selected``: (F,) bool. Open mesh edges of the selection count as boundary too.
    """
    edges, owner = edge_faces(faces)
    keep = selected[owner]
    e = edges[keep]
    if len(e) == 0:
        return e
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq[counts == 1]


def point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, S) distances from points (P, 3) to segments a (S, 3) -> b (S, 3)."""
    ab = b - a
    denom = np.maximum((ab * ab).sum(1), 1e-18)
    ap = points[:, None, :] - a[None]
    t = np.clip((ap * ab[None]).sum(-1) / denom[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


@dataclass
class SilhouetteHull:
    """Visual hull of a mesh from its three axis projections, on a regular grid (axis-aligned frame).

    For projection axis ``a`` and the other two axes ``(b, c)``, ``lo[a]``/``hi[a]`` are (Nb, Nc) arrays of
    the lowest/highest coordinate along ``a`` of the surface over each cell (``+inf``/``-inf`` when empty).
    A point is inside the hull when it lies within the interval of its cell in all three projections.
    """

    origin: np.ndarray  # (3,) lower corner of the grid
    cell: float  # metres
    shape: tuple[int, int, int]
    lo: list[np.ndarray]
    hi: list[np.ndarray]

    @classmethod
    def build(cls, points: np.ndarray, cell: float = 0.02, pad: float = 0.04) -> SilhouetteHull:
        """From dense surface samples ``points`` (N, 3) of the mesh (see :func:`sample_surface`)."""
        origin = points.min(0) - pad
        shape = tuple(int(s) for s in np.ceil((points.max(0) + pad - origin) / cell).astype(int) + 1)
        idx = np.floor((points - origin) / cell).astype(np.int64)
        lo, hi = [], []
        for a in range(3):
            b, c = [k for k in range(3) if k != a]
            flat = idx[:, b] * shape[c] + idx[:, c]
            lo_a = np.full(shape[b] * shape[c], np.inf)
            hi_a = np.full(shape[b] * shape[c], -np.inf)
            np.minimum.at(lo_a, flat, points[:, a])
            np.maximum.at(hi_a, flat, points[:, a])
            # Samples leave holes between them: widen each interval to its 3x3 neighbourhood, which also
            # makes the hull (slightly) conservative.
            lo.append(minimum_filter(lo_a.reshape(shape[b], shape[c]), size=3, mode="constant", cval=np.inf))
            hi.append(maximum_filter(hi_a.reshape(shape[b], shape[c]), size=3, mode="constant", cval=-np.inf))
        return cls(origin=origin, cell=cell, shape=shape, lo=lo, hi=hi)

    def extent(self, axis: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) lowest and highest surface coordinate along ``axis`` over each point's cell of the
        projection along that axis (``+inf``/``-inf`` outside the grid or over empty cells)."""
        b, c = [k for k in range(3) if k != axis]
        idx = np.floor((points - self.origin) / self.cell).astype(np.int64)
        ib, ic = idx[:, b], idx[:, c]
        ok = (ib >= 0) & (ib < self.shape[b]) & (ic >= 0) & (ic < self.shape[c])
        lo = np.full(len(points), np.inf)
        hi = np.full(len(points), -np.inf)
        lo[ok] = self.lo[axis][ib[ok], ic[ok]]
        hi[ok] = self.hi[axis][ib[ok], ic[ok]]
        return lo, hi

    def depth_inside(self, points: np.ndarray) -> np.ndarray:
        """(N,) how far inside the hull each point is (metres; the minimum over the three projections of
        the distance to the nearer end of its cell's interval); negative outside."""
        idx = np.floor((points - self.origin) / self.cell).astype(np.int64)
        depth = np.full(len(points), np.inf)
        for a in range(3):
            b, c = [k for k in range(3) if k != a]
            ib, ic = idx[:, b], idx[:, c]
            ok = (ib >= 0) & (ib < self.shape[b]) & (ic >= 0) & (ic < self.shape[c])
            d = np.full(len(points), -np.inf)
            lo = self.lo[a][ib[ok], ic[ok]]
            hi = self.hi[a][ib[ok], ic[ok]]
            x = points[ok, a]
            d[ok] = np.minimum(x - lo, hi - x)
            depth = np.minimum(depth, d)
        return depth
