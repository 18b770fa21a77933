"""Z-buffer triangle rasteriser (numba), producing the fragments every later stage uses.

The rasteriser is split from shading, PyTorch3D-style: it returns per-pixel fragments (depth, face id,
barycentrics, back-face flag, mesh id) and shaders live elsewhere.

Method: homogeneous rasterisation (Olano & Greer 1997). For a triangle with camera-frame vertices
``v0, v1, v2`` (columns of ``M``) and a pixel ray ``d = K^-1 (u, v, 1)`` (z = 1), ``w = M^-1 d`` gives the
ray's hit point ``P = M w / sum(w)``: the pixel is covered iff all ``w_i >= 0``; its camera depth is
``1 / sum(w)`` and its perspective-correct barycentrics are ``w / sum(w)``. This is exact ray casting per
pixel centre, so the result matches a ray tracer, and it needs no clipping for triangles that cross the
camera plane: a ray hits the triangle behind the camera only with all ``w_i <= 0``, which is rejected.

Conventions: pixel ``(col, row)`` is sampled at its centre ``(u, v) = (col, row)`` (see ``augment.camera``).
Near plane: fragments with depth below ``near`` are discarded (the triangle is clipped per pixel, not
dropped). Degenerate faces (zero area, or edge-on through the camera centre) produce no fragments.
A face is a *back face* when its normal ``(v1 - v0) x (v2 - v0)`` points away from the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

DEFAULT_NEAR = 0.05  # metres


@dataclass
class Raster:
    """Fragments of one or more meshes rasterised into one depth buffer.

    Attributes:
        depth: (H, W) float32 camera z in metres of the nearest surface, ``np.inf`` where empty.
        face_id: (H, W) int32 face index within its mesh, -1 where empty.
        bary: (H, W, 3) float32 perspective-correct barycentrics of that face.
        backface: (H, W) bool, the visible fragment belongs to a back face.
        mesh_id: (H, W) int32 which mesh of the scene (the ``mesh_id`` passed in), -1 where empty.
    """

    depth: np.ndarray
    face_id: np.ndarray
    bary: np.ndarray
    backface: np.ndarray
    mesh_id: np.ndarray

    @classmethod
    def empty(cls, height: int, width: int) -> Raster:
        return cls(
            depth=np.full((height, width), np.inf, dtype=np.float32),
            face_id=np.full((height, width), -1, dtype=np.int32),
            bary=np.zeros((height, width, 3), dtype=np.float32),
            backface=np.zeros((height, width), dtype=np.bool_),
            mesh_id=np.full((height, width), -1, dtype=np.int32),
        )

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape

    def mask(self, mesh_id: int | None = None) -> np.ndarray:
        """(H, W) bool coverage, of all meshes or of one."""
        if mesh_id is None:
            return self.face_id >= 0
        return self.mesh_id == mesh_id


@numba.njit(cache=True, nogil=True)
def _raster_kernel(verts, faces, kmat, kinv, near, depth, face_id, bary, backface, mesh_ids, mesh_id, face_mask):
    height, width = depth.shape
    n_faces = faces.shape[0]
    k00, k01, k02 = kinv[0, 0], kinv[0, 1], kinv[0, 2]
    k11, k12 = kinv[1, 1], kinv[1, 2]
    fx, skew, cx = kmat[0, 0], kmat[0, 1], kmat[0, 2]
    fy, cy = kmat[1, 1], kmat[1, 2]
    us = np.empty(6)
    vs = np.empty(6)
    for f in range(n_faces):
        if face_mask.shape[0] > 0 and not face_mask[f]:
            continue
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, az = verts[i0, 0], verts[i0, 1], verts[i0, 2]
        bx, by, bz = verts[i1, 0], verts[i1, 1], verts[i1, 2]
        ccx, ccy, ccz = verts[i2, 0], verts[i2, 1], verts[i2, 2]
        if az < near and bz < near and ccz < near:
            continue
        # Screen-space bounding box of the part of the triangle in front of the near plane:
        # project the vertices in front and the crossings of each edge with z = near.
        n = 0
        for e in range(3):
            if e == 0:
                px, py, pz, qx, qy, qz = ax, ay, az, bx, by, bz
            elif e == 1:
                px, py, pz, qx, qy, qz = bx, by, bz, ccx, ccy, ccz
            else:
                px, py, pz, qx, qy, qz = ccx, ccy, ccz, ax, ay, az
            if pz >= near:
                us[n] = fx * px / pz + skew * py / pz + cx
                vs[n] = fy * py / pz + cy
                n += 1
            if (pz >= near) != (qz >= near):
                s = (near - pz) / (qz - pz)
                ix = px + s * (qx - px)
                iy = py + s * (qy - py)
                us[n] = fx * ix / near + skew * iy / near + cx
                vs[n] = fy * iy / near + cy
                n += 1
        umin = us[0]
        umax = us[0]
        vmin = vs[0]
        vmax = vs[0]
        for j in range(1, n):
            umin = min(umin, us[j])
            umax = max(umax, us[j])
            vmin = min(vmin, vs[j])
            vmax = max(vmax, vs[j])
        if not (umax >= 0.0 and vmax >= 0.0 and umin <= width - 1.0 and vmin <= height - 1.0):
            continue
        c0 = max(0, int(np.ceil(umin)))
        c1 = min(width - 1, int(np.floor(umax)))
        r0 = max(0, int(np.ceil(vmin)))
        r1 = min(height - 1, int(np.floor(vmax)))
        if c0 > c1 or r0 > r1:
            continue
        # M = [a b c] (columns); w = M^-1 d = adj(M) d / det.
        det = ax * (by * ccz - bz * ccy) - bx * (ay * ccz - az * ccy) + ccx * (ay * bz - az * by)
        if abs(det) < 1e-14:
            continue
        inv = 1.0 / det
        m00 = (by * ccz - bz * ccy) * inv
        m01 = (bz * ccx - bx * ccz) * inv
        m02 = (bx * ccy - by * ccx) * inv
        m10 = (ccy * az - ccz * ay) * inv
        m11 = (ccz * ax - ccx * az) * inv
        m12 = (ccx * ay - ccy * ax) * inv
        m20 = (ay * bz - az * by) * inv
        m21 = (az * bx - ax * bz) * inv
        m22 = (ax * by - ay * bx) * inv
        # w_i is affine in (col, row): w_i = A_i col + B_i row + C_i with d = kinv @ (col, row, 1).
        a0 = m00 * k00
        b0 = m00 * k01 + m01 * k11
        e0 = m00 * k02 + m01 * k12 + m02
        a1 = m10 * k00
        b1 = m10 * k01 + m11 * k11
        e1 = m10 * k02 + m11 * k12 + m12
        a2 = m20 * k00
        b2 = m20 * k01 + m21 * k11
        e2 = m20 * k02 + m21 * k12 + m22
        # The normal (b - a) x (c - a) dotted with a equals det: det > 0 <=> normal points away.
        is_back = det > 0.0
        for r in range(r0, r1 + 1):
            w0r = b0 * r + e0
            w1r = b1 * r + e1
            w2r = b2 * r + e2
            for c in range(c0, c1 + 1):
                w0 = a0 * c + w0r
                if w0 < 0.0:
                    continue
                w1 = a1 * c + w1r
                if w1 < 0.0:
                    continue
                w2 = a2 * c + w2r
                if w2 < 0.0:
                    continue
                s = w0 + w1 + w2
                if s <= 0.0:
                    continue
                z = 1.0 / s
                if z < near or z >= depth[r, c]:
                    continue
                depth[r, c] = z
                face_id[r, c] = f
                bary[r, c, 0] = w0 * z
                bary[r, c, 1] = w1 * z
                bary[r, c, 2] = w2 * z
                backface[r, c] = is_back
                mesh_ids[r, c] = mesh_id


_EMPTY_MASK = np.zeros(0, dtype=np.bool_)


def rasterize(
    vertices_cam: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    *,
    out: Raster | None = None,
    mesh_id: int = 0,
    near: float = DEFAULT_NEAR,
    face_mask: np.ndarray | None = None,
) -> Raster:
    """Rasterise a triangle mesh given in the camera frame.

    Args:
        vertices_cam: (V, 3) camera frame (x right, y down, z forward), metres.
        faces: (F, 3) 0-based vertex indices.
        K: (3, 3) intrinsics (the last row must be ``0 0 1``).
        height, width: image size in pixels; ignored when ``out`` is given.
        out: an existing :class:`Raster` to draw into (several meshes share one depth buffer; nothing
            is copied). Its arrays are updated in place and it is returned.
        mesh_id: written to ``Raster.mesh_id`` where this mesh wins the depth test.
        near: fragments closer than this camera z (metres) are discarded.
        face_mask: optional (F,) bool, rasterise only these faces (face ids stay those of ``faces``).
    Returns:
        The :class:`Raster`.
    """
    verts = np.ascontiguousarray(vertices_cam, dtype=np.float64)
    tri = np.ascontiguousarray(faces, dtype=np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"vertices_cam must be (V, 3), got {verts.shape}")
    if tri.ndim != 2 or tri.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got {tri.shape}")
    if tri.size and (tri.min() < 0 or tri.max() >= verts.shape[0]):
        raise ValueError(f"face index out of range [0, {verts.shape[0]}): min {tri.min()}, max {tri.max()}")
    K = np.asarray(K, dtype=np.float64)
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise ValueError(f"K's last row must be [0, 0, 1], got {K[2].tolist()}")
    raster = Raster.empty(height, width) if out is None else out
    mask = _EMPTY_MASK if face_mask is None else np.ascontiguousarray(face_mask, dtype=np.bool_)
    if face_mask is not None and mask.shape[0] != tri.shape[0]:
        raise ValueError(f"face_mask must have {tri.shape[0]} entries, got {mask.shape[0]}")
    _raster_kernel(
        verts,
        tri,
        K,
        np.linalg.inv(K),
        float(near),
        raster.depth,
        raster.face_id,
        raster.bary,
        raster.backface,
        raster.mesh_id,
        int(mesh_id),
        mask,
    )
    return raster


def interpolate(raster: Raster, attributes: np.ndarray, faces: np.ndarray, mesh_id: int | None = None) -> np.ndarray:
    """Interpolate per-vertex attributes at covered pixels.

    Args:
        raster: fragments.
        attributes: (V, C) per-vertex values of the mesh ``faces`` index into.
        faces: (F, 3) the faces used when rasterising.
        mesh_id: restrict to fragments of this mesh (required when several meshes share the raster).
    Returns:
        (N, C) values at the covered pixels, in row-major order of ``np.nonzero(mask)``.
    """
    mask = raster.mask(mesh_id)
    fid = raster.face_id[mask]
    b = raster.bary[mask].astype(np.float64)
    tri = np.asarray(faces)[fid]
    A = np.asarray(attributes, dtype=np.float64)
    return A[tri[:, 0]] * b[:, 0:1] + A[tri[:, 1]] * b[:, 1:2] + A[tri[:, 2]] * b[:, 2:3]


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals: the sum of the adjacent faces' ``(v1 - v0) x (v2 - v0)``.

    Follows the faces' winding (see the back-face convention above); a vertex whose face normals cancel
    gets a zero normal.
    """
    V = np.asarray(vertices)
    F = np.asarray(faces)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    vn = np.zeros_like(V)
    for k in range(3):  # bincount per component: faster than np.add.at
        for c in range(3):
            vn[:, c] += np.bincount(F[:, k], weights=fn[:, c], minlength=len(V))
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
