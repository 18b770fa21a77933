"""Movable parts (paper Sec. "Synthesizing VUS Data", eqs. 1-4): open a part and warp its pixels.

Two warps, chosen by ``warp=``:

* ``forward_knn`` (the paper): the part's visible source pixels with depth are back-projected (eq. 1),
  turned about the hinge and re-projected (eq. 2), splatted with a z-test; the holes left by the sparse
  splat are filled by K-nearest-neighbour linear blending (eqs. 3-4, K = 8) and the result is smoothed with
  a bilateral filter.
* ``inverse``: the opened part is re-rendered; each of its pixels is carried back through the inverse
  motion (the same surface point in the closed pose) and the source image is sampled there bilinearly.
  There are no holes by construction; KNN blending is used only where that source point was not visible
  (self-occluded or hidden by another car).

Both return colours for the opened part's front-facing pixels in a crop of the image; the reverse side,
the revealed interior and compositing are other modules' work.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numba
import numpy as np
from scipy.spatial import cKDTree

from augment.camera import axis_angle_rotation, backproject, pose_to_rt, project
from augment.edit.scene import PART_INDEX, Crop, ModelData, RasterPool, SceneCar, model_data, projected_crop
from augment.raster import Raster, rasterize
from augment.shading import EnvMap, linear_to_srgb, shade, srgb_to_linear

WARPS = ("inverse", "forward_knn")
KNN_K = 8  # eqs. 3-4


@dataclass(frozen=True)
class PartMotion:
    """Opening of one movable part: ``angle`` radians about its hinge (positive opens)."""

    part: str
    angle: float


@dataclass
class OpenedCar:
    """The car re-rendered with its parts moved, in a crop covering the closed and the opened car.

    Attributes:
        crop: window of the full image.
        K: (3, 3) intrinsics of the crop (``crop.shift_K(K_full)``).
        K_full: (3, 3) intrinsics of the full image.
        raster: fragments of the opened car alone, crop-sized (``mesh_id`` 0).
        face_part: (h, w) int16 ``PART_NAMES`` index of the visible face, -1 body, -2 empty.
        moved: (h, w) bool, visible face belongs to a moved part.
        vertices_closed / vertices_open: (V', 3) float64 camera frame, split mesh.
        motions: the motions applied.
    """

    crop: Crop
    K: np.ndarray
    K_full: np.ndarray
    raster: Raster
    face_part: np.ndarray
    moved: np.ndarray
    vertices_closed: np.ndarray
    vertices_open: np.ndarray
    motions: tuple[PartMotion, ...]


def part_rotation(car: SceneCar, motion: PartMotion) -> tuple[np.ndarray, np.ndarray]:
    """``(R_o, t_o)`` of eq. 2 in the model frame for one part motion."""
    if car.parts is None or motion.part not in car.parts.parts:
        raise KeyError(f"model {car.model!r} has no annotated part {motion.part!r}")
    hinge = car.parts.parts[motion.part].hinge
    if hinge is None:
        raise ValueError(f"model {car.model!r}: part {motion.part!r} is not movable (no hinge)")
    return axis_angle_rotation(hinge.direction, motion.angle), np.asarray(hinge.origin, dtype=np.float64)


def open_vertices(car: SceneCar, data: ModelData, motions: tuple[PartMotion, ...]) -> np.ndarray:
    """(V', 3) float64 model-frame split vertices with each part turned about its hinge (eq. 2's
    ``R_o (P - t_o) + t_o``)."""
    v = data.vertices.copy()
    for m in motions:
        R_o, t_o = part_rotation(car, m)
        idx = data.part_vertices[m.part]
        v[idx] = (v[idx] - t_o) @ R_o.T + t_o
    return v


def render_opened(
    car: SceneCar,
    motions: tuple[PartMotion, ...],
    K: np.ndarray,
    height: int,
    width: int,
    pool: RasterPool | None = None,
) -> OpenedCar | None:
    """Render the opened car in a crop; None when nothing of it (closed or open) is in the image."""
    data = model_data(car)
    R, t = pose_to_rt(car.pose)
    closed = data.vertices @ R.T + t
    opened = open_vertices(car, data, motions) @ R.T + t
    crop = projected_crop(np.concatenate([closed, opened]), K, height, width)
    if crop.empty():
        return None
    Kc = crop.shift_K(K)
    raster = Raster.empty(crop.height, crop.width) if pool is None else pool.get("opened", crop.height, crop.width)
    rasterize(opened, data.faces, Kc, crop.height, crop.width, out=raster, mesh_id=0)
    fid = raster.face_id
    face_part = np.where(fid >= 0, data.face_part[np.maximum(fid, 0)], np.int16(-2)).astype(np.int16)
    moved_ids = np.array([PART_INDEX[m.part] for m in motions], dtype=np.int16)
    moved = np.isin(face_part, moved_ids)
    return OpenedCar(
        crop=crop,
        K=Kc,
        K_full=np.array(K, dtype=np.float64),
        raster=raster,
        face_part=face_part,
        moved=moved,
        vertices_closed=closed,
        vertices_open=opened,
        motions=tuple(motions),
    )


#: Car paint as the relighting models it: Fresnel reflectance at normal incidence and GGX roughness of a
#: clear-coated paint (glossy: the environment's reflection moves over the panel as it turns).
PAINT_SPECULAR = 0.05
PAINT_ROUGHNESS = 0.3
#: Bounds of the shading ratio carried onto a pixel (a model that predicts near-black for a lit pixel must
#: not blow it up or crush it).
RELIGHT_RATIO = (0.05, 20.0)


def _gouraud_normals(data: ModelData, fid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vertices of the faces ``fid`` (one per pixel): their sorted ids, model-frame unit normals, and
    ``(N, 3)`` rows of those arrays for each pixel's three corners. A vertex whose adjacent faces cancel
    gets the normal of a visible face it belongs to."""
    faces, pixel_face = np.unique(fid, return_inverse=True)
    corners = data.faces[faces]
    vids, inv = np.unique(corners.ravel(), return_inverse=True)
    corner = inv.reshape(corners.shape)[pixel_face]
    normals = data.vertex_normals[vids].copy()
    bad = np.linalg.norm(normals, axis=1) < 0.5
    if bad.any():  # the face of the last pixel that has the vertex as a corner
        flat = corner.ravel()
        slot = np.nonzero(bad[flat])[0]
        normals[flat[slot]] = data.face_normals[fid[slot // 3]]
    return vids, normals, corner


def relight_moved(
    rgb: np.ndarray, rows: np.ndarray, cols: np.ndarray, car: SceneCar, opened: OpenedCar, env: EnvMap
) -> np.ndarray:
    """Re-shade the moved part's outer-side pixels for their new orientation.

    The warp (eqs. 1-4) carries each surface point's colour from the closed image, lit as the part faced
    before it turned. Under the scene's environment map a clear-coated paint (diffuse + GGX/Fresnel
    specular, ``augment.shading.shade``) shows ``L = a D(n) + S(n)``: ``D`` the diffuse radiance of a white
    surface, ``S`` the coat's glossy reflection. The albedo ``a`` (RGB) of each moved part is fitted to all
    of its warped colours by least squares, ``sum D (L - S) / sum D^2`` per channel (one paint per panel:
    a glint, a hole filled by KNN or a mis-warped pixel does not set its own albedo). Each pixel is then
    multiplied by the model's ratio at the turned against the closed normal,
    ``L' = L (a D(R n) + S(R n)) / (a D(n) + S(n))``, bounded by :data:`RELIGHT_RATIO`. A ratio scales the
    warp's error with the pixel's level, where an additive change would carry the closed image's error
    unscaled into a darker result. Normals are the split mesh's smooth vertex normals; the model is
    evaluated at the part's vertices (view directions of the closed and the opened pose) and interpolated
    over each face (Gouraud). An unturned part is left exactly as it was.

    Args:
        rgb: (N, 3) float sRGB 0-255 warped colours of the pixels (``rows``, ``cols``) of ``opened``'s crop.
        car, opened: the edited car and its opened render. env: the scene's lighting (camera frame).
    Returns:
        (N, 3) float32 sRGB 0-255.
    """
    data = model_data(car)
    R, _ = pose_to_rt(car.pose)
    fid = opened.raster.face_id[rows, cols]
    bary = opened.raster.bary[rows, cols].astype(np.float64)
    vids, n_model, corner = _gouraud_normals(data, fid)
    n_closed = n_model @ R.T
    n_open = n_closed.copy()
    for m in opened.motions:
        sel = np.isin(vids, data.part_vertices[m.part])
        R_o, _ = part_rotation(car, m)
        n_open[sel] = n_model[sel] @ R_o.T @ R.T

    def diffuse_and_specular(n: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        view = -points / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-12)
        spec = shade(n, view, 0.0, env, specular=PAINT_SPECULAR, roughness=PAINT_ROUGHNESS)
        return shade(n, view, 1.0, env, specular=PAINT_SPECULAR, roughness=PAINT_ROUGHNESS) - spec, spec

    # (V, 12): closed diffuse and specular, opened diffuse and specular; interpolated over each face at once.
    at_vertices = np.hstack(
        diffuse_and_specular(n_closed, opened.vertices_closed[vids])
        + diffuse_and_specular(n_open, opened.vertices_open[vids])
    )
    D0, S0, D1, S1 = np.split(np.einsum("nk,nkc->nc", bary, at_vertices[corner]), 4, axis=1)
    closed = srgb_to_linear(np.clip(rgb, 0, 255)).astype(np.float64)
    out = closed.copy()
    part = data.face_part[fid]
    for m in opened.motions:
        q = np.flatnonzero(part == PART_INDEX[m.part])
        if q.size == 0:
            continue
        fit = np.sum(D0[q] * (closed[q] - S0[q]), axis=0) / np.maximum(np.sum(D0[q] ** 2, axis=0), 1e-12)
        albedo = np.clip(fit, 0.0, 1.0)
        m0 = albedo * D0[q] + S0[q]
        m1 = albedo * D1[q] + S1[q]
        ratio = np.where(m0 > 1e-6, m1 / np.maximum(m0, 1e-6), 1.0)
        out[q] = closed[q] * np.clip(ratio, *RELIGHT_RATIO)
    return linear_to_srgb(out).astype(np.float32)


# ------------------------------------------------------------------------------------------- eqs. 3-4


def knn_fill(valid_xy: np.ndarray, valid_rgb: np.ndarray, hole_xy: np.ndarray, k: int = KNN_K) -> np.ndarray:
    """K-nearest-neighbour linear blending (eqs. 3-4).

    ``C(h) = sum_i w_i C(u_i)`` over the K nearest valued pixels ``u_i`` with
    ``w_i = (1 - ||h - u_i||^2 / d_max^2)^2`` normalised to sum to one, ``d_max`` the distance to the
    (K+1)-th nearest valued pixel. (The paper writes ``/ d_max``; squaring ``d_max`` keeps the ratio
    dimensionless, as in the embedded-deformation weights it cites, so weights fall from 1 to 0.)

    Args:
        valid_xy: (N, 2) pixel coordinates with a value; valid_rgb: (N, C) their values.
        hole_xy: (M, 2) pixel coordinates to fill.
    Returns:
        (M, C) float32 blended values (zeros when N == 0).
    """
    M = hole_xy.shape[0]
    C = valid_rgb.shape[1] if valid_rgb.ndim == 2 else 1
    if M == 0 or valid_xy.shape[0] == 0:
        return np.zeros((M, C), dtype=np.float32)
    n = valid_xy.shape[0]
    kq = min(k + 1, n)
    tree = cKDTree(valid_xy, balanced_tree=False, compact_nodes=False)
    dist, idx = tree.query(hole_xy, k=kq)
    if kq == 1:
        dist, idx = dist[:, None], idx[:, None]
    if kq == k + 1:
        d_max = dist[:, k : k + 1]
        dist, idx = dist[:, :k], idx[:, :k]
    else:  # fewer than K+1 valued pixels: the farthest one bounds the support
        d_max = dist[:, -1:] + 1.0
    d_max = np.maximum(d_max, 1e-6)
    w = (1.0 - (dist / d_max) ** 2) ** 2
    s = w.sum(axis=1, keepdims=True)
    w = np.where(s > 1e-12, w / np.maximum(s, 1e-12), 1.0 / w.shape[1])
    vals = np.asarray(valid_rgb, dtype=np.float32).reshape(n, C)[idx]  # (M, k, C)
    return np.einsum("mk,mkc->mc", w.astype(np.float32), vals)


# ------------------------------------------------------------------------------------------ forward


@numba.njit(cache=True, nogil=True)
def _splat_kernel(rows, cols, z, part, colors, target_part, target_depth, tol, zbuf, out, hit):
    height, width = zbuf.shape
    for n in range(rows.shape[0]):
        r = rows[n]
        c = cols[n]
        if r < 0 or c < 0 or r >= height or c >= width:
            continue
        # The splat lands only on the same part's front side in the opened render, and not behind the
        # surface that render shows there (z-test against the rest of the car).
        if target_part[r, c] != part[n]:
            continue
        if z[n] > target_depth[r, c] + tol:
            continue
        if z[n] < zbuf[r, c]:
            zbuf[r, c] = z[n]
            hit[r, c] = True
            for ch in range(3):
                out[r, c, ch] = colors[n, ch]


def _source_part_pixels(scene_raster: Raster, car_index: int, data: ModelData, crop: Crop, part: str):
    """Rows, cols (crop coords) and depth of the part's pixels visible in the source image."""
    sl = crop.slices
    fid = scene_raster.face_id[sl]
    own = (scene_raster.mesh_id[sl] == car_index) & (fid >= 0)
    is_part = np.zeros_like(own)
    is_part[own] = data.face_part[fid[own]] == PART_INDEX[part]
    rows, cols = np.nonzero(is_part)
    return rows, cols, scene_raster.depth[sl][rows, cols].astype(np.float64)


def warp_forward_knn(
    image: np.ndarray,
    scene_raster: Raster,
    car_index: int,
    car: SceneCar,
    opened: OpenedCar,
    target: np.ndarray,
    bilateral: bool = True,
    timings: dict | None = None,
) -> np.ndarray:
    """Paper mode: eq. 1 -> eq. 2 -> z-tested splat -> KNN holes (eqs. 3-4) -> bilateral filter.

    Args:
        image: (H, W, 3) uint8 current image (source colours).
        scene_raster: full-scene fragments before this car's edit (its own pixels give D(u)).
        target: (h, w) bool crop pixels to colour (the opened part's front side, visible).
    Returns:
        (h, w, 3) float32 colours, valid where ``target``.
    """
    t0 = time.perf_counter()
    data = model_data(car)
    crop = opened.crop
    R_g, t_g = pose_to_rt(car.pose)
    h, w = crop.height, crop.width
    out = np.zeros((h, w, 3), dtype=np.float32)
    zbuf = np.full((h, w), np.inf, dtype=np.float64)
    hit = np.zeros((h, w), dtype=np.bool_)
    target_part = np.where(target, opened.face_part, np.int16(-3)).astype(np.int16)
    target_depth = opened.raster.depth.astype(np.float64)
    img_crop = image[crop.slices]
    for m in opened.motions:
        rows, cols, depth = _source_part_pixels(scene_raster, car_index, data, crop, m.part)
        if rows.size == 0:
            continue
        uv = np.stack([cols + crop.x0, rows + crop.y0], axis=1).astype(np.float64)
        P = backproject(uv, depth, opened.K_full, R_g, t_g)  # eq. 1, model frame
        R_o, t_o = part_rotation(car, m)
        moved = (P - t_o) @ R_o.T + t_o  # eq. 2, inner part
        uv_new, z_new = project(moved @ R_g.T + t_g, opened.K)  # eq. 2, crop pixel coords
        ok = np.isfinite(uv_new[:, 0]) & (z_new > 0)
        # Pixel-centre convention: the paper's floor of a corner-based coordinate is round() here.
        c_new = np.rint(np.where(ok, uv_new[:, 0], -1)).astype(np.int64)
        r_new = np.rint(np.where(ok, uv_new[:, 1], -1)).astype(np.int64)
        part_ids = np.full(rows.size, PART_INDEX[m.part], dtype=np.int16)
        colors = img_crop[rows, cols].astype(np.float32)
        tol = 0.02 + 0.002 * float(np.median(z_new[ok])) if ok.any() else 0.02
        _splat_kernel(r_new, c_new, z_new, part_ids, colors, target_part, target_depth, tol, zbuf, out, hit)
    t1 = time.perf_counter()
    holes = target & ~hit
    if holes.any():
        vr, vc = np.nonzero(hit)
        hr, hc = np.nonzero(holes)
        if vr.size:
            out[hr, hc] = knn_fill(
                np.stack([vc, vr], 1).astype(np.float64), out[vr, vc], np.stack([hc, hr], 1).astype(np.float64)
            )
        else:  # the part was not visible at all: nothing to warp, use the car's mean colour
            out[hr, hc] = _fallback_colour(img_crop, scene_raster, car_index, crop)
    if bilateral and target.any():
        rr, cc = np.nonzero(target)
        y0, y1, x0, x1 = rr.min(), rr.max() + 1, cc.min(), cc.max() + 1
        patch = np.clip(out[y0:y1, x0:x1], 0, 255).astype(np.uint8)
        # Outside the target the patch holds the source so the filter sees real edges, not black.
        outside = ~target[y0:y1, x0:x1]
        patch[outside] = img_crop[y0:y1, x0:x1][outside]
        filt = cv2.bilateralFilter(patch, d=5, sigmaColor=25.0, sigmaSpace=2.0)
        region = out[y0:y1, x0:x1]
        region[~outside] = filt[~outside]
    if timings is not None:
        t2 = time.perf_counter()
        timings["warp"] = timings.get("warp", 0.0) + (t1 - t0) * 1e3
        timings["fill"] = timings.get("fill", 0.0) + (t2 - t1) * 1e3
    return out


def _fallback_colour(img_crop: np.ndarray, scene_raster: Raster, car_index: int, crop: Crop) -> np.ndarray:
    own = scene_raster.mesh_id[crop.slices] == car_index
    if own.any():
        return img_crop[own].astype(np.float32).mean(axis=0)
    return img_crop.reshape(-1, 3).astype(np.float32).mean(axis=0)


# ------------------------------------------------------------------------------------------ inverse


def warp_inverse(
    image: np.ndarray,
    scene_raster: Raster,
    car_index: int,
    car: SceneCar,
    opened: OpenedCar,
    target: np.ndarray,
    timings: dict | None = None,
) -> np.ndarray:
    """Inverse mode: sample the source at the pre-motion position of every opened-part pixel.

    The pre-motion point of an opened-render pixel is the same surface point of the same face in the
    closed pose (its barycentrics on the closed vertices), i.e. ``R_o^-1 (P' - t_o) + t_o`` of the
    back-projected pixel ``P'`` (eq. 1), exactly. It counts as visible in the source when the full-scene
    raster shows this car's same part there at the same depth; other pixels are KNN-blended (eqs. 3-4)
    from the visible ones.

    Returns:
        (h, w, 3) float32 colours, valid where ``target``.
    """
    t0 = time.perf_counter()
    data = model_data(car)
    crop = opened.crop
    h, w = crop.height, crop.width
    out = np.zeros((h, w, 3), dtype=np.float32)
    rows, cols = np.nonzero(target)
    if rows.size == 0:
        return out
    fid = opened.raster.face_id[rows, cols]
    b = opened.raster.bary[rows, cols].astype(np.float64)
    tri = data.faces[fid]
    Vc = opened.vertices_closed
    P = Vc[tri[:, 0]] * b[:, 0:1] + Vc[tri[:, 1]] * b[:, 1:2] + Vc[tri[:, 2]] * b[:, 2:3]
    uv, z = project(P, opened.K_full)
    H, W = scene_raster.depth.shape
    ok = np.isfinite(uv[:, 0]) & (z > 0)
    u = np.where(ok, uv[:, 0], -10.0)
    v = np.where(ok, uv[:, 1], -10.0)
    ci = np.rint(u).astype(np.int64)
    ri = np.rint(v).astype(np.int64)
    inside = ok & (ci >= 0) & (ri >= 0) & (ci < W) & (ri < H)
    visible = np.zeros(rows.size, dtype=bool)
    if inside.any():
        ii = np.nonzero(inside)[0]
        src_mesh = scene_raster.mesh_id[ri[ii], ci[ii]]
        src_face = scene_raster.face_id[ri[ii], ci[ii]]
        src_depth = scene_raster.depth[ri[ii], ci[ii]]
        same_part = (src_mesh == car_index) & (src_face >= 0)
        own = np.flatnonzero(same_part)  # other cars' face ids index other models
        same_part[own] = data.face_part[src_face[own]] == data.face_part[fid[ii[own]]]
        tol = 0.02 + 0.004 * z[ii]
        visible[ii] = same_part & (np.abs(src_depth - z[ii]) < tol)
    vis = np.nonzero(visible)[0]
    if vis.size:
        mapx = u[vis].astype(np.float32).reshape(1, -1)
        mapy = v[vis].astype(np.float32).reshape(1, -1)
        samples = _remap_rows(image, mapx, mapy)
        out[rows[vis], cols[vis]] = samples
    t1 = time.perf_counter()
    hid = np.nonzero(~visible)[0]
    if hid.size:
        if vis.size:
            out[rows[hid], cols[hid]] = knn_fill(
                np.stack([cols[vis], rows[vis]], 1).astype(np.float64),
                out[rows[vis], cols[vis]],
                np.stack([cols[hid], rows[hid]], 1).astype(np.float64),
            )
        else:
            out[rows[hid], cols[hid]] = _fallback_colour(image[crop.slices], scene_raster, car_index, crop)
    if timings is not None:
        t2 = time.perf_counter()
        timings["warp"] = timings.get("warp", 0.0) + (t1 - t0) * 1e3
        timings["fill"] = timings.get("fill", 0.0) + (t2 - t1) * 1e3
    return out


def _remap_rows(image: np.ndarray, mapx: np.ndarray, mapy: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` at (1, N) maps, in chunks under cv2.remap's 32767 side limit."""
    n = mapx.shape[1]
    res = np.empty((n, 3), dtype=np.float32)
    step = 32000
    for s in range(0, n, step):
        e = min(n, s + step)
        res[s:e] = cv2.remap(
            image, mapx[:, s:e], mapy[:, s:e], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )[0].astype(np.float32)
    return res
