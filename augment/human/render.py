"""Render a textured human (and a carried case) into an image against the scene's depth buffer.

* Rasterised with :func:`augment.raster.rasterize` into a crop around the person's projection (the crop's
  intrinsics shift the principal point), so the cost follows the person's size, not the image's.
* Shaded with :func:`augment.shading.shade` under the scene's :class:`augment.shading.EnvMap` (the one
  the VUS edit used); ``env=None`` uses a fixed clear sky.
* Depth-correct compositing: a person pixel is drawn where its depth is below the scene's depth buffer
  (every car of the scene rasterised into it), so cars in front occlude the person.
* A soft contact shadow darkens the ground under the person: body points are splatted onto the ground
  plane with weight ``exp(-height / 0.15 m)``, blurred, and looked up for every ground pixel of the crop.
* Labels: the visible person mask and box, COCO-17 keypoints with visibility (2 visible, 1 occluded by
  the scene or by the carried case, 0 outside the image).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from augment.camera import pixel_rays, project
from augment.masks import bbox_from_mask
from augment.raster import rasterize, vertex_normals
from augment.shading import EnvMap, linear_to_srgb, shade, srgb_to_linear

_DEFAULT_ENV: EnvMap | None = None


def default_env() -> EnvMap:
    """A fixed clear sky with the sun high behind the camera's right (camera frame)."""
    global _DEFAULT_ENV
    if _DEFAULT_ENV is None:
        _DEFAULT_ENV = EnvMap.sky(sun_direction=[0.35, -0.8, -0.45])
    return _DEFAULT_ENV


@dataclass
class RenderOutput:
    """Full-image results (H, W) unless noted."""

    image: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 scene depth with the person and case drawn in
    person_mask: np.ndarray  # bool, visible person pixels
    object_mask: np.ndarray  # bool, visible luggage pixels
    crop: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive) of the rendered window


def _crop_box(points_cam: np.ndarray, K: np.ndarray, H: int, W: int, pad: int) -> tuple[int, int, int, int] | None:
    uv, z = project(points_cam, K)
    ok = z > 0.05
    if not ok.any():
        return None
    u, v = uv[ok, 0], uv[ok, 1]
    x0, x1 = int(np.floor(u.min())) - pad, int(np.ceil(u.max())) + pad + 1
    y0, y1 = int(np.floor(v.min())) - pad, int(np.ceil(v.max())) + pad + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, x1, y1


def render_human(
    image: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    verts_cam: np.ndarray,
    faces: np.ndarray,
    uv: np.ndarray,
    face_uv: np.ndarray,
    texture: np.ndarray,
    ground_cam: tuple[np.ndarray, float],
    env: EnvMap | None = None,
    luggage: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    shadow_strength: float = 0.55,
    timings: dict | None = None,
    inplace: bool = False,
) -> RenderOutput:
    """Draw the person into a copy of ``image`` (``inplace``: into ``image`` and ``depth`` themselves).

    Args:
        image: (H, W, 3) uint8 sRGB. depth: (H, W) float32 scene depth (camera z, metres, inf empty).
        K: (3, 3) intrinsics of ``image``.
        verts_cam, faces: the posed body in the camera frame; uv (T, 2), face_uv (F, 3): its UVs.
        texture: (T', T', 3) float32 linear albedo (row 0 = v 1).
        ground_cam: ``(n, d)``, the ground plane ``n . X = d`` in the camera frame (n unit, pointing up).
        env: lighting (None -> :func:`default_env`).
        luggage: ``(vertices_cam (8, 3), faces (12, 3), albedo (3,) linear)`` or None.
        timings: dict to add stage times (ms) to.
        inplace: draw into ``image`` and ``depth`` (the output's ``image``/``depth`` are those arrays)
            instead of full-frame copies, for callers that own the buffers.
    """
    import time

    t0 = time.perf_counter()
    env = env or default_env()
    H, W = depth.shape
    out_img = image if inplace else image.copy()
    out_depth = depth if inplace else depth.copy()
    person = np.zeros((H, W), bool)
    obj = np.zeros((H, W), bool)
    pts = verts_cam if luggage is None else np.concatenate([verts_cam, luggage[0]])
    box = _crop_box(pts, K, H, W, pad=2)
    if box is None:
        return RenderOutput(out_img, out_depth, person, obj, (0, 0, 0, 0))
    x0, y0, x1, y1 = box
    # Extend the crop downwards/sideways for the contact shadow on the ground.
    hgt = y1 - y0
    sx0, sx1 = max(0, x0 - hgt // 6), min(W, x1 + hgt // 6)
    sy0, sy1 = y0, min(H, y1 + hgt // 10)
    Kc = np.asarray(K, dtype=np.float64).copy()
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    h, w = y1 - y0, x1 - x0
    r = rasterize(verts_cam, faces, Kc, h, w, mesh_id=1)
    if luggage is not None:
        rasterize(luggage[0], luggage[1], Kc, h, w, out=r, mesh_id=2)
    scene_d = depth[y0:y1, x0:x1]
    vis = (r.face_id >= 0) & (r.depth < scene_d)
    t1 = time.perf_counter()

    rows, cols = np.nonzero(vis)
    mid = r.mesh_id[rows, cols]
    fid = r.face_id[rows, cols]
    bary = r.bary[rows, cols].astype(np.float64)
    uvpix = np.column_stack([cols + x0, rows + y0]).astype(np.float64)
    rays = pixel_rays(uvpix, K)
    view = -rays / np.linalg.norm(rays, axis=1, keepdims=True)
    normals = np.zeros((len(rows), 3))
    albedo = np.zeros((len(rows), 3))
    hp = mid == 1
    if hp.any():
        vn = vertex_normals(verts_cam, faces)
        tri = faces[fid[hp]]
        b = bary[hp]
        normals[hp] = np.einsum("nk,nkc->nc", b, vn[tri])
        tuv = face_uv[fid[hp]]
        uvs = np.einsum("nk,nkc->nc", b, uv[tuv])
        T = texture.shape[0]
        tc = np.clip((uvs[:, 0] * T).astype(np.int64), 0, T - 1)
        tr = np.clip(((1.0 - uvs[:, 1]) * T).astype(np.int64), 0, T - 1)
        albedo[hp] = texture[tr, tc]
    lp = mid == 2
    if lp.any():
        lv, lf, lalb = luggage
        fn = np.cross(lv[lf[:, 1]] - lv[lf[:, 0]], lv[lf[:, 2]] - lv[lf[:, 0]])
        normals[lp] = fn[fid[lp]]
        albedo[lp] = lalb
    rough = np.where(hp, 0.75, 0.45)
    spec = np.where(hp, 0.03, 0.05)
    rgb = shade(normals, view, albedo, env, specular=spec, roughness=rough)
    out_img[rows + y0, cols + x0] = linear_to_srgb(rgb)
    out_depth[rows + y0, cols + x0] = r.depth[rows, cols]
    person[rows[hp] + y0, cols[hp] + x0] = True
    obj[rows[lp] + y0, cols[lp] + x0] = True
    t2 = time.perf_counter()

    if shadow_strength > 0:
        _contact_shadow(
            out_img, out_depth, person | obj, K, verts_cam, ground_cam, (sx0, sy0, sx1, sy1), shadow_strength
        )
    t3 = time.perf_counter()
    if timings is not None:
        timings["raster"] = timings.get("raster", 0.0) + (t1 - t0) * 1e3
        timings["shade"] = timings.get("shade", 0.0) + (t2 - t1) * 1e3
        timings["shadow"] = timings.get("shadow", 0.0) + (t3 - t2) * 1e3
    return RenderOutput(out_img, out_depth, person, obj, box)


def _contact_shadow(
    img: np.ndarray,
    depth: np.ndarray,
    drawn: np.ndarray,
    K: np.ndarray,
    verts_cam: np.ndarray,
    ground_cam: tuple[np.ndarray, float],
    box: tuple[int, int, int, int],
    strength: float,
    cell: float = 0.02,
    falloff: float = 0.15,
) -> None:
    n, d = ground_cam
    n = np.asarray(n, dtype=np.float64)
    h = verts_cam[::4] @ n - d  # height above ground
    keep = (h > -0.05) & (h < 0.6)
    if not keep.any():
        return
    P = verts_cam[::4][keep]
    wgt = np.exp(-np.maximum(h[keep], 0.0) / falloff)
    # Ground-plane basis.
    e1 = np.cross(n, [0.0, 0.0, 1.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    c0 = P.mean(0) - (P.mean(0) @ n - d) * n
    a, b = (P - c0) @ e1, (P - c0) @ e2
    half = 1.2
    size = int(2 * half / cell)
    ia = np.clip(((a + half) / cell).astype(np.int64), 0, size - 1)
    ib = np.clip(((b + half) / cell).astype(np.int64), 0, size - 1)
    grid = np.zeros((size, size), np.float32)
    np.add.at(grid, (ia, ib), wgt.astype(np.float32))
    grid = cv2.GaussianBlur(grid, (0, 0), 0.08 / cell)
    if grid.max() <= 0:
        return
    grid = np.clip(grid / (np.percentile(grid[grid > 0], 90) + 1e-6), 0, 1)
    x0, y0, x1, y1 = box
    yy, xx = np.mgrid[y0:y1, x0:x1]
    rays = pixel_rays(np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64), K)
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = d / denom
    G = rays * s[:, None]  # ray-ground intersections (z is the camera depth)
    ok = (s > 0) & np.isfinite(s)
    ga = np.clip(((G - c0) @ e1 + half) / cell, 0, size - 1).astype(np.int64)
    gb = np.clip(((G - c0) @ e2 + half) / cell, 0, size - 1).astype(np.int64)
    inside = ok & (np.abs((G - c0) @ e1) < half) & (np.abs((G - c0) @ e2) < half)
    val = np.where(inside, grid[ga, gb], 0.0).reshape(yy.shape)
    # Only where the scene shows the ground there (nothing nearer than the ground point) and not the person.
    gz = G[:, 2].reshape(yy.shape)
    sd = depth[y0:y1, x0:x1]
    val = val * ((sd >= gz - 0.05) & ~drawn[y0:y1, x0:x1])
    if not val.any():
        return
    patch = srgb_to_linear(img[y0:y1, x0:x1])
    patch *= (1.0 - strength * val)[..., None]
    img[y0:y1, x0:x1] = linear_to_srgb(patch)


def keypoint_labels(keypoints_cam: np.ndarray, K: np.ndarray, scene_depth: np.ndarray) -> np.ndarray:
    """(17, 3) COCO ``[x, y, v]``: v = 2 visible, 1 occluded by the scene (its depth is nearer than the
    keypoint's), 0 outside the image (x = y = 0, as COCO stores unlabelled points)."""
    H, W = scene_depth.shape
    uv, z = project(keypoints_cam, K)
    out = np.zeros((len(keypoints_cam), 3))
    for k in range(len(keypoints_cam)):
        u, v = uv[k]
        if not (np.isfinite(u) and z[k] > 0):
            continue
        c, rr = int(round(u)), int(round(v))
        if not (0 <= c < W and 0 <= rr < H):
            continue
        out[k] = (u, v, 2.0 if scene_depth[rr, c] > z[k] else 1.0)
    return out


def hide_behind_object(
    keypoints: np.ndarray, keypoints_cam: np.ndarray, K: np.ndarray, object_mask: np.ndarray, depth: np.ndarray
) -> np.ndarray:
    """``keypoints`` (17, 3) of :func:`keypoint_labels` with ``v = 2`` turned to ``1`` where the carried
    object is drawn nearer than the keypoint (COCO: labelled, not visible): a knee behind the case.

    :func:`keypoint_labels` tests against the scene before the person is drawn, so it cannot see the case,
    which is drawn with the person. ``object_mask`` (H, W) bool and ``depth`` (H, W) come from
    :func:`render_human` (the depth with the person and the case drawn in).
    """
    out = keypoints.copy()
    _, z = project(keypoints_cam, K)
    for k in np.flatnonzero(out[:, 2] == 2):
        c, r = int(round(float(out[k, 0]))), int(round(float(out[k, 1])))
        if object_mask[r, c] and depth[r, c] < z[k]:
            out[k, 2] = 1.0
    return out


def mask_bbox(mask: np.ndarray) -> list[float]:
    """COCO ``[x, y, w, h]`` (pixels) of a boolean mask; zeros when empty (``augment.masks.bbox_from_mask``)."""
    return list(bbox_from_mask(mask))
