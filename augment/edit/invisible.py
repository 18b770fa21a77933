"""Invisible regions of an opened part (paper, "Generating Invisible Vehicle Region").

* **Interior** (body opening revealed by the part): the paper fills it with gray; ``interior="dark"``
  draws a random dark gray per car, ``interior="patch"`` copies a darkened random patch of the image.
* **Reverse side** of the part facing the camera: shaded with a BRDF (Lambertian diffuse + a glossy
  specular lobe, per-part material) under an environment map estimated from the image itself
  (:func:`estimate_env_map`: a lat-long map whose upper hemisphere comes from the image's upper region and
  lower hemisphere from its lower region/ground). Diffuse light uses the map's 9 spherical-harmonic
  coefficients (irradiance, Ramamoorthi & Hanrahan 2001); specular light reads a blurred copy of the map in
  the mirror direction. ``envmap="none"`` shades with a flat colour: the paper's "w/o env. map" ablation.

Environment frame: up = camera -y, forward = camera +z, right = camera +x; the lat-long map has polar
angle theta from up (rows, 0..pi) and azimuth phi (columns, -pi..pi, 0 = forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

INTERIOR_MODES = ("gray", "dark", "patch")
ENVMAP_MODES = ("image", "none")
ENV_H, ENV_W = 32, 64


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB in [0, 1] -> linear."""
    x = np.asarray(x, dtype=np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, x * 12.92, 1.055 * x ** (1 / 2.4) - 0.055).astype(np.float32)


@dataclass
class EnvMap:
    """Environment lighting estimated from one image.

    Attributes:
        latlong: (ENV_H, ENV_W, 3) float32 linear radiance.
        sh: (9, 3) float32 SH coefficients of the radiance (real SH, bands 0-2).
        specular: (ENV_H, ENV_W, 3) float32 blurred radiance for the glossy lobe.
    """

    latlong: np.ndarray
    sh: np.ndarray
    specular: np.ndarray


def _texel_directions(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (h, w, 3) in the camera frame of lat-long texel centres, and solid angles (h, w)."""
    theta = (np.arange(h) + 0.5) / h * np.pi
    phi = (np.arange(w) + 0.5) / w * 2 * np.pi - np.pi
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(th) * np.sin(ph), -np.cos(th), np.sin(th) * np.cos(ph)], axis=-1)
    d_omega = np.sin(th) * (np.pi / h) * (2 * np.pi / w)
    return d, d_omega


def _sh_basis(d: np.ndarray) -> np.ndarray:
    """(..., 9) real SH basis at unit directions given in the environment frame (x right, y up, z fwd)."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.stack([
        0.282095 * np.ones_like(x),
        0.488603 * y, 0.488603 * z, 0.488603 * x,
        1.092548 * x * y, 1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z,
        0.546274 * (x * x - y * y)], axis=-1)


def _cam_to_env(d: np.ndarray) -> np.ndarray:
    """Camera-frame directions -> environment frame (x right, y up, z forward)."""
    return np.stack([d[..., 0], -d[..., 1], d[..., 2]], axis=-1)


_DIRS, _DOMEGA = _texel_directions(ENV_H, ENV_W)
_BASIS = _sh_basis(_cam_to_env(_DIRS))  # (H, W, 9)
# Lambertian convolution constants per band (Ramamoorthi & Hanrahan): A0 = pi, A1 = 2pi/3, A2 = pi/4.
_A = np.array([np.pi, 2 * np.pi / 3, 2 * np.pi / 3, 2 * np.pi / 3] + [np.pi / 4] * 5, dtype=np.float64)


def estimate_env_map(image: np.ndarray, band: float = 0.35) -> EnvMap:
    """Lat-long environment map from an image (after Lalonde et al.'s sky/ground split, simplified).

    The upper hemisphere is the image's top ``band`` fraction (sky, buildings), the lower hemisphere its
    bottom ``band`` (road); each is mirrored to cover 360 degrees of azimuth with the image centre forward.

    Args:
        image: (H, W, 3) uint8 RGB.
    """
    H = image.shape[0]
    nb = max(1, int(round(band * H)))
    small_w = ENV_W // 2
    top = cv2.resize(image[:nb], (small_w, ENV_H // 2), interpolation=cv2.INTER_AREA)
    bottom = cv2.resize(image[H - nb:], (small_w, ENV_H // 2), interpolation=cv2.INTER_AREA)
    # Columns: phi from -pi to pi with the image centre at phi = 0; the image spans the front half and its
    # mirror the back half.
    def wrap(x):
        full = np.concatenate([x[:, ::-1], x, x[:, ::-1]], axis=1)  # back-left | front | back-right
        q = small_w // 2
        return full[:, q:q + ENV_W]
    latlong = np.concatenate([wrap(top), wrap(bottom)], axis=0)
    latlong = srgb_to_linear(latlong.astype(np.float32) / 255.0)
    w = (_DOMEGA[..., None] * latlong).reshape(-1, 3)
    sh = _BASIS.reshape(-1, 9).T @ w  # (9, 3)
    # Azimuth wraps around: blur a horizontally tiled copy and keep the middle.
    tiled = np.concatenate([latlong[:, -8:], latlong, latlong[:, :8]], axis=1)
    spec = cv2.GaussianBlur(tiled, (0, 0), sigmaX=3.0, borderType=cv2.BORDER_REPLICATE)[:, 8:8 + ENV_W]
    return EnvMap(latlong=latlong.astype(np.float32), sh=sh.astype(np.float32), specular=spec.astype(np.float32))


def irradiance(env: EnvMap, normals_cam: np.ndarray) -> np.ndarray:
    """(N, 3) float32 irradiance E(n) from the SH coefficients at camera-frame unit normals (N, 3)."""
    basis = _sh_basis(_cam_to_env(normals_cam))  # (N, 9)
    return np.maximum((basis * _A[None, :]) @ env.sh.astype(np.float64), 0.0).astype(np.float32)


def _lookup(latlong: np.ndarray, d_cam: np.ndarray) -> np.ndarray:
    h, w = latlong.shape[:2]
    theta = np.arccos(np.clip(-d_cam[:, 1], -1.0, 1.0))
    phi = np.arctan2(d_cam[:, 0], d_cam[:, 2])
    r = np.clip((theta / np.pi * h).astype(np.int64), 0, h - 1)
    c = np.clip(((phi + np.pi) / (2 * np.pi) * w).astype(np.int64), 0, w - 1)
    return latlong[r, c]


@dataclass(frozen=True)
class Material:
    """Reverse-side material of a part: base albedo (linear RGB), how much of the car's paint shows,
    specular reflectance at normal incidence and a glossiness exponent."""

    albedo: tuple[float, float, float]
    paint_mix: float
    specular: float
    shininess: float


#: Door inner trim is dark plastic/fabric; bonnet and trunk undersides are painted sheet metal.
MATERIALS: dict[str, Material] = {
    "door": Material(albedo=(0.05, 0.05, 0.055), paint_mix=0.25, specular=0.04, shininess=8.0),
    "bonnet": Material(albedo=(0.12, 0.12, 0.12), paint_mix=0.6, specular=0.08, shininess=24.0),
    "trunk": Material(albedo=(0.12, 0.12, 0.12), paint_mix=0.6, specular=0.08, shininess=24.0),
}


def material_for(part: str) -> Material:
    return MATERIALS["door" if part.startswith("door") else part]


def shade_reverse_side(points_cam: np.ndarray, normals_cam: np.ndarray, material: Material,
                       paint_rgb: np.ndarray, env: EnvMap | None) -> np.ndarray:
    """Shade reverse-side pixels.

    Args:
        points_cam: (N, 3) camera-frame surface points, metres (view direction = -P).
        normals_cam: (N, 3) unit normals, any sign (turned towards the camera here).
        material: the part's material; paint_rgb: (3,) uint8-range sRGB paint colour of the car.
        env: lighting, or None for the flat-colour ablation.
    Returns:
        (N, 3) float32 sRGB in [0, 255].
    """
    paint = srgb_to_linear(np.asarray(paint_rgb, dtype=np.float32) / 255.0)
    albedo = (1 - material.paint_mix) * np.asarray(material.albedo, np.float32) + material.paint_mix * paint
    if env is None:
        return np.broadcast_to(linear_to_srgb(albedo * 1.5) * 255.0, (points_cam.shape[0], 3)).astype(np.float32)
    view = -points_cam / np.maximum(np.linalg.norm(points_cam, axis=1, keepdims=True), 1e-9)
    n = normals_cam * np.sign(np.sum(normals_cam * view, axis=1, keepdims=True) + 1e-12)
    diffuse = albedo[None, :] * irradiance(env, n) / np.pi
    ndv = np.clip(np.sum(n * view, axis=1, keepdims=True), 0.0, 1.0)
    refl = 2 * ndv * n - view
    fresnel = material.specular + (1 - material.specular) * (1 - ndv) ** 5  # Schlick
    spec = fresnel * _lookup(env.specular, refl) * (material.shininess + 2) / (material.shininess + 8)
    return (linear_to_srgb(diffuse + spec) * 255.0).astype(np.float32)


def fill_interior(n: int, mode: str, rng: np.random.Generator, image: np.ndarray | None = None,
                  gray: int = 72) -> np.ndarray:
    """(n, 3) float32 colours for revealed interior pixels.

    ``gray``: the paper's constant gray; ``dark``: one random dark gray per call; ``patch``: a darkened
    random patch of ``image`` (use :func:`interior_patch` for spatially coherent patches).
    """
    if mode == "gray":
        return np.full((n, 3), float(gray), dtype=np.float32)
    if mode == "dark":
        level = float(rng.uniform(20.0, 80.0))
        return np.full((n, 3), level, dtype=np.float32)
    raise ValueError(f"interior mode {mode!r}: expected one of {', '.join(INTERIOR_MODES)}")


def interior_patch(image: np.ndarray, rows: np.ndarray, cols: np.ndarray, rng: np.random.Generator,
                   darken: float = 0.45) -> np.ndarray:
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
