"""Invisible regions of an opened part (paper, "Generating Invisible Vehicle Region").

* **Interior** (body opening revealed by the part): the paper fills it with gray; ``interior="dark"``
  draws a random dark gray per car, ``interior="patch"`` copies a darkened random patch of the image.
* **Reverse side** of the part facing the camera: shaded with a BRDF (``augment.shading.shade``: Lambert
  diffuse + GGX/Fresnel specular, per-part :class:`Material`) under an environment map estimated from the
  image itself (:func:`estimate_env_map`: a lat-long map whose upper hemisphere is the image's upper region,
  sky and buildings, and whose lower hemisphere is its lower region, the road; diffuse light from its 9 SH
  coefficients, glossy light from its blurred copy). ``envmap="none"`` shades with a flat colour: the
  paper's "w/o env. map" ablation.

Directions are in the camera frame (``augment.shading``'s convention: up = -y).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from augment.shading import LUMINANCE, EnvMap, latlong_directions, linear_to_srgb, shade, srgb_to_linear

INTERIOR_MODES = ("gray", "dark", "patch")
ENVMAP_MODES = ("image", "none")
ENV_H = 32  # lat-long map rows (columns = 2 * rows)


def estimate_env_map(image: np.ndarray, band: float = 0.35) -> EnvMap:
    """Lat-long environment map of an image (after Lalonde et al.'s sky/ground split, simplified).

    The upper hemisphere is the image's top ``band`` fraction, the lower hemisphere its bottom ``band``;
    each is mirrored to cover 360 degrees of azimuth with the image centre straight ahead (+z). The sun is
    the brightest direction of the upper hemisphere, with an irradiance of 1.5x its mean radiance.

    Args:
        image: (H, W, 3) uint8 RGB.
    Returns:
        ``augment.shading.EnvMap`` (linear radiance, camera frame).
    """
    H = image.shape[0]
    nb = max(1, int(round(band * H)))
    half_w = ENV_H  # the image covers half the azimuth (ENV_H of 2 * ENV_H columns)
    # Subsample before the area resize: the map is 32 x 64 texels, full-resolution averaging is wasted.
    step = max(1, image.shape[1] // (8 * half_w))
    top = cv2.resize(np.ascontiguousarray(image[:nb:step, ::step]), (half_w, ENV_H // 2), interpolation=cv2.INTER_AREA)
    bottom = cv2.resize(
        np.ascontiguousarray(image[H - nb :: step, ::step]), (half_w, ENV_H // 2), interpolation=cv2.INTER_AREA
    )

    def wrap(x):  # columns -pi..pi: mirrored back half | image (front) | mirrored back half
        full = np.concatenate([x[:, ::-1], x, x[:, ::-1]], axis=1)
        q = half_w // 2
        return full[:, q : q + 2 * ENV_H]

    lin = srgb_to_linear(np.concatenate([wrap(top), wrap(bottom)], axis=0))
    upper = lin[: ENV_H // 2]
    lum = upper @ LUMINANCE
    r, c = np.unravel_index(int(np.argmax(lum)), lum.shape)
    sun_dir = latlong_directions(ENV_H, 2 * ENV_H)[r, c]
    return EnvMap(lin, sun_dir, 1.5 * upper.reshape(-1, 3).mean(0))


@dataclass(frozen=True)
class Material:
    """Reverse-side material of a part: base albedo (linear RGB), how much of the car's paint colour
    shows through, Fresnel reflectance at normal incidence and GGX roughness."""

    albedo: tuple[float, float, float]
    paint_mix: float
    specular: float
    roughness: float


#: Door inner trim is dark plastic/fabric; bonnet and trunk undersides are painted sheet metal.
MATERIALS: dict[str, Material] = {
    "door": Material(albedo=(0.05, 0.05, 0.055), paint_mix=0.25, specular=0.04, roughness=0.7),
    "bonnet": Material(albedo=(0.12, 0.12, 0.12), paint_mix=0.6, specular=0.05, roughness=0.45),
    "trunk": Material(albedo=(0.12, 0.12, 0.12), paint_mix=0.6, specular=0.05, roughness=0.45),
}


def material_for(part: str) -> Material:
    return MATERIALS["door" if part.startswith("door") else part]


def shade_reverse_side(
    points_cam: np.ndarray, normals_cam: np.ndarray, material: Material, paint_rgb: np.ndarray, env: EnvMap | None
) -> np.ndarray:
    """Shade reverse-side pixels.

    Args:
        points_cam: (N, 3) camera-frame surface points, metres (view direction = -P).
        normals_cam: (N, 3) unit normals, any sign (``shade`` turns them towards the camera).
        material: the part's material; paint_rgb: (3,) sRGB 0-255 paint colour of the car.
        env: lighting, or None for the flat-colour ablation.
    Returns:
        (N, 3) float32 sRGB in [0, 255].
    """
    paint = srgb_to_linear(np.asarray(paint_rgb, dtype=np.float32).clip(0, 255).astype(np.uint8))
    albedo = (1 - material.paint_mix) * np.asarray(material.albedo, np.float32) + material.paint_mix * paint
    n = points_cam.shape[0]
    if env is None:
        flat = linear_to_srgb(np.clip(albedo * 1.5, 0, 1)[None, :]).astype(np.float32)
        return np.broadcast_to(flat, (n, 3)).copy()
    view = -points_cam / np.maximum(np.linalg.norm(points_cam, axis=1, keepdims=True), 1e-9)
    rgb = shade(normals_cam, view, albedo, env, specular=material.specular, roughness=material.roughness)
    return linear_to_srgb(rgb).astype(np.float32)


def fill_interior(n: int, mode: str, rng: np.random.Generator, gray: int = 72) -> np.ndarray:
    """(n, 3) float32 colours for revealed interior pixels of the constant modes.

    ``gray``: the paper's constant gray (level ``gray``); ``dark``: one random dark gray per call. The
    ``patch`` mode of ``INTERIOR_MODES`` needs pixel positions and is :func:`interior_patch`.
    """
    if mode == "gray":
        return np.full((n, 3), float(gray), dtype=np.float32)
    if mode == "dark":
        level = float(rng.uniform(20.0, 80.0))
        return np.full((n, 3), level, dtype=np.float32)
    raise ValueError(f"interior mode {mode!r}: fill_interior takes 'gray' or 'dark' ('patch' is interior_patch)")


def interior_patch(
    image: np.ndarray, rows: np.ndarray, cols: np.ndarray, rng: np.random.Generator, darken: float = 0.45
) -> np.ndarray:
    """Colours of a random, darkened image patch laid over pixels ``(rows, cols)``: (n, 3) float32."""
    H, W = image.shape[:2]
    if rows.size == 0:
        return np.zeros((0, 3), np.float32)
    r0, c0 = rows.min(), cols.min()
    ph, pw = rows.max() - r0 + 1, cols.max() - c0 + 1
    oy = int(rng.integers(0, max(1, H - ph + 1)))
    ox = int(rng.integers(0, max(1, W - pw + 1)))
    rr = np.clip(rows - r0 + oy, 0, H - 1)
    cc = np.clip(cols - c0 + ox, 0, W - 1)
    return image[rr, cc].astype(np.float32) * darken
