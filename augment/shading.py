"""Environment-map shading shared by the synthetic world and the image editor (the paper's "reverse side of
the part rendered with a BRDF under an environment map").

API
---
* :class:`EnvMap` — a lat-long RGB radiance map (linear, float32) of the sky *without* the sun, plus the sun
  as a directional light (``sun_direction``, ``sun_irradiance``). Built from a photo/HDR-like array with
  :meth:`EnvMap.from_latlong` or procedurally with :meth:`EnvMap.sky`. It precomputes
  ``sh`` (9, 3): the order-2 spherical-harmonic projection of the map, giving diffuse irradiance
  (Ramamoorthi & Hanrahan 2001) with :meth:`EnvMap.irradiance`, and ``blurred``: a blurred copy of the map
  for glossy reflections, looked up with :meth:`EnvMap.radiance`.
* :func:`shade` — per-pixel diffuse (Lambert) + specular (GGX microfacet for the sun, Fresnel-Schlick
  weighted map lookup for the environment) BRDF. Inputs are flat arrays of N shading points; every
  material input broadcasts against (N,).
* :func:`linear_to_srgb` / :func:`srgb_to_linear` — uint8 sRGB <-> linear float.

Frames and units
----------------
All directions are unit 3-vectors in **one frame shared by the map, the normals and the view directions**;
in this project that is the camera frame (x right, y down, z forward, ``augment.camera``). The map's "up"
is ``-y`` of that frame. Lat-long layout of ``image`` (H, W, 3): row ``r`` is elevation
``theta = pi/2 - pi (r + 0.5) / H`` (row 0 looks straight up, -y), column ``c`` is azimuth
``phi = 2 pi (c + 0.5) / W - pi`` measured from +z towards +x, so direction
``d = (cos(theta) sin(phi), -sin(theta), cos(theta) cos(phi))``.

Radiance is linear, unitless (1.0 ~ a white diffuse surface lit by a unit sky). ``sun_irradiance`` is the
irradiance on a surface facing the sun. The shaded output is linear radiance; clip and gamma-encode with
:func:`linear_to_srgb`.

Example::

    env = EnvMap.sky(sun_direction=[0.3, -0.8, 0.5], rng=np.random.default_rng(0))
    rgb = shade(normals, view_dirs, albedo=[0.6, 0.1, 0.1], env=env, specular=0.04, roughness=0.3)
    img[mask] = linear_to_srgb(rgb)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

#: Luminance of linear RGB (Rec. 709 primaries): for radiance, e.g. the brightest direction of a map.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
#: Luma of gamma-encoded sRGB values (Rec. 601 weights, OpenCV's gray): for pixel levels as stored.
LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)

# Ramamoorthi & Hanrahan (2001), eq. 13 constants.
_C1, _C2, _C3, _C4, _C5 = 0.429043, 0.511664, 0.743125, 0.886227, 0.247708


def _normalize(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def latlong_directions(height: int, width: int) -> np.ndarray:
    """(H, W, 3) float64 unit direction of each lat-long pixel centre (see the module's layout)."""
    theta = np.pi / 2 - np.pi * (np.arange(height) + 0.5) / height
    phi = 2 * np.pi * (np.arange(width) + 0.5) / width - np.pi
    ct, st = np.cos(theta)[:, None], np.sin(theta)[:, None]
    sp, cp = np.sin(phi)[None, :], np.cos(phi)[None, :]
    return np.stack(np.broadcast_arrays(ct * sp, -st, ct * cp), axis=-1)


def directions_to_latlong(d: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (col, row) pixel coordinates (pixel-centre convention) of (N, 3) unit directions."""
    d = _normalize(d)
    theta = np.arcsin(np.clip(-d[:, 1], -1.0, 1.0))
    phi = np.arctan2(d[:, 0], d[:, 2])
    col = (phi + np.pi) / (2 * np.pi) * width - 0.5
    row = (np.pi / 2 - theta) / np.pi * height - 0.5
    return col, row


def _sh_basis(d: np.ndarray) -> np.ndarray:
    """(N, 9) real SH basis Y_00, Y_1-1, Y_10, Y_11, Y_2-2, Y_2-1, Y_20, Y_21, Y_22 in the map's
    up-aligned frame (x, y_up, z) with y_up = -y."""
    x, y, z = d[:, 0], -d[:, 1], d[:, 2]
    return np.stack(
        [
            np.full_like(x, 0.282095),
            0.488603 * y,
            0.488603 * z,
            0.488603 * x,
            1.092548 * x * y,
            1.092548 * y * z,
            0.315392 * (3 * z * z - 1),
            1.092548 * x * z,
            0.546274 * (x * x - y * y),
        ],
        axis=1,
    )


def _sample_bilinear(image: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """Bilinear lookup in a lat-long map; wraps in azimuth, clamps in elevation. Returns (N, 3) float32."""
    H, W = image.shape[:2]
    # BORDER_WRAP wraps both axes: clamping rows to [0, H - 1] leaves only the azimuth wrap active.
    mx = np.ascontiguousarray(np.mod(col + 0.5, W) - 0.5, dtype=np.float32).reshape(1, -1)
    my = np.ascontiguousarray(np.clip(row, 0, H - 1), dtype=np.float32).reshape(1, -1)
    chunks = []
    for start in range(0, mx.shape[1], 32000):  # cv2.remap needs map sides < 32767
        sl = slice(start, start + 32000)
        part = cv2.remap(image, mx[:, sl], my[:, sl], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        chunks.append(part.reshape(-1, 3))
    return np.concatenate(chunks) if chunks else np.zeros((0, 3), np.float32)


@dataclass
class EnvMap:
    """Lighting of one scene: a lat-long sky map (sun excluded) and the sun as a directional light.

    Attributes:
        image: (H, W, 3) float32 linear radiance, lat-long layout of the module docstring.
        sun_direction: (3,) float64 unit vector pointing *towards* the sun, same frame as the map.
        sun_irradiance: (3,) float64 linear RGB irradiance of the sun on a surface facing it.
        blur_sigma_deg: angular blur of ``blurred`` (degrees), the glossy lobe width of rough surfaces.
        sh: (9, 3) float64 SH coefficients of ``image`` (computed in ``__post_init__``).
        blurred: (H, W, 3) float32 blurred ``image`` (computed in ``__post_init__``).
    """

    image: np.ndarray
    sun_direction: np.ndarray
    sun_irradiance: np.ndarray
    blur_sigma_deg: float = 20.0
    sh: np.ndarray = field(init=False, repr=False)
    blurred: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        img = np.asarray(self.image, dtype=np.float32)
        if img.ndim != 3 or img.shape[2] != 3 or img.shape[1] != 2 * img.shape[0]:
            raise ValueError(f"EnvMap.image must be (H, 2H, 3) lat-long, got shape {img.shape}")
        self.image = img
        self.sun_direction = _normalize(np.asarray(self.sun_direction, dtype=np.float64).reshape(3))
        self.sun_irradiance = np.asarray(self.sun_irradiance, dtype=np.float64).reshape(3)
        H, W = img.shape[:2]
        d = latlong_directions(H, W).reshape(-1, 3)
        theta = np.pi / 2 - np.pi * (np.arange(H) + 0.5) / H
        solid = (np.cos(theta)[:, None] * (np.pi / H) * (2 * np.pi / W) * np.ones((1, W))).reshape(-1)
        self.sh = _sh_basis(d).T @ (img.reshape(-1, 3).astype(np.float64) * solid[:, None])
        sigma_px = self.blur_sigma_deg / 180.0 * H
        # Wrap horizontally (azimuth is periodic), replicate at the poles.
        pad = int(np.ceil(3 * sigma_px))
        padded = np.concatenate([img[:, -pad:], img, img[:, :pad]], axis=1) if pad else img
        blurred = cv2.GaussianBlur(padded, (0, 0), sigmaX=max(sigma_px, 1e-3), borderType=cv2.BORDER_REPLICATE)
        self.blurred = np.ascontiguousarray(blurred[:, pad : pad + W] if pad else blurred, dtype=np.float32)

    @classmethod
    def from_latlong(
        cls, image: np.ndarray, sun_direction=None, sun_irradiance=None, blur_sigma_deg: float = 20.0
    ) -> EnvMap:
        """From a lat-long array (uint8 sRGB or float linear). Without ``sun_direction`` the sun is the
        brightest pixel's direction and ``sun_irradiance`` defaults to 2x the map's mean radiance."""
        img = np.asarray(image)
        lin = srgb_to_linear(img) if img.dtype == np.uint8 else img.astype(np.float32)
        if sun_direction is None:
            lum = lin @ LUMINANCE
            r, c = np.unravel_index(int(np.argmax(lum)), lum.shape)
            sun_direction = latlong_directions(*lum.shape)[r, c]
        if sun_irradiance is None:
            sun_irradiance = 2.0 * lin.reshape(-1, 3).mean(0)
        return cls(lin, sun_direction, sun_irradiance, blur_sigma_deg)

    @classmethod
    def sky(
        cls,
        sun_direction,
        rng: np.random.Generator | None = None,
        height: int = 32,
        zenith=(0.25, 0.45, 0.9),
        horizon=(0.75, 0.82, 0.92),
        ground=(0.25, 0.24, 0.22),
        sun_irradiance=(2.6, 2.45, 2.2),
        jitter: float = 0.15,
    ) -> EnvMap:
        """A procedural clear sky: zenith-to-horizon gradient above, a flat ground colour below, a glow
        around the sun. ``rng`` jitters the colours by up to ``jitter`` (relative), deterministically."""
        zen, hor, gnd = (np.asarray(c, dtype=np.float64) for c in (zenith, horizon, ground))
        sun_e = np.asarray(sun_irradiance, dtype=np.float64)
        if rng is not None and jitter > 0:
            zen = zen * (1 + rng.uniform(-jitter, jitter, 3))
            hor = hor * (1 + rng.uniform(-jitter, jitter, 3))
            gnd = gnd * (1 + rng.uniform(-jitter, jitter, 3))
            sun_e = sun_e * (1 + rng.uniform(-jitter, jitter))
        d = latlong_directions(height, 2 * height)
        up = -d[..., 1:2]
        t = np.clip(up, 0, 1) ** 0.5
        sky = hor * (1 - t) + zen * t
        s = _normalize(np.asarray(sun_direction, dtype=np.float64).reshape(3))
        cos_sun = np.clip(d @ s, -1, 1)[..., None]
        sky = sky + 0.6 * np.exp((cos_sun - 1) * 8.0) * np.array([1.0, 0.9, 0.7])
        img = np.where(up >= 0, sky, gnd * (0.6 + 0.4 * np.clip(-up + 1, 0, 1)))
        return cls(img.astype(np.float32), s, sun_e)

    def irradiance(self, normals: np.ndarray) -> np.ndarray:
        """(N, 3) float64 diffuse irradiance from the sky map (sun excluded) for (N, 3) unit normals."""
        n = _normalize(normals)
        x, y, z = n[:, 0], -n[:, 1], n[:, 2]
        L = self.sh
        e = (
            _C4 * L[0]
            + 2 * _C2 * (L[3] * x[:, None] + L[1] * y[:, None] + L[2] * z[:, None])
            + _C5 * L[6] * (3 * z * z - 1)[:, None]  # _C3 z^2 - _C5 with _C3 = 3 _C5
            + 2 * _C1 * (L[4] * (x * y)[:, None] + L[7] * (x * z)[:, None] + L[5] * (y * z)[:, None])
            + _C1 * L[8] * (x * x - y * y)[:, None]
        )
        return np.maximum(e, 0.0)

    def radiance(self, directions: np.ndarray, roughness: np.ndarray | float = 0.0) -> np.ndarray:
        """(N, 3) float64 radiance arriving from (N, 3) directions; ``roughness`` in [0, 1] blends the sharp
        map (0) with the blurred one (1) per direction."""
        H, W = self.image.shape[:2]
        col, row = directions_to_latlong(directions, H, W)
        sharp = _sample_bilinear(self.image, col, row)
        r = np.broadcast_to(np.clip(np.asarray(roughness, dtype=np.float64), 0, 1), (len(col),))[:, None]
        if not np.any(r > 0):
            return sharp.astype(np.float64)
        soft = _sample_bilinear(self.blurred, col, row)
        w = np.sqrt(r)
        return (sharp * (1 - w) + soft * w).astype(np.float64)


def _per_point(value, n: int, channels: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0 or (channels > 1 and a.shape == (channels,)):
        return np.broadcast_to(a, (n, channels) if channels > 1 else (n,))
    return a.reshape(n, channels) if channels > 1 else a.reshape(n)


def shade(
    normals: np.ndarray,
    view_dirs: np.ndarray,
    albedo,
    env: EnvMap,
    specular=0.04,
    roughness=0.5,
    sun_visibility=1.0,
    emission=0.0,
    ambient_occlusion=1.0,
) -> np.ndarray:
    """Shade N surface points: Lambert diffuse + GGX specular (sun) + Fresnel-weighted glossy map reflection.

    ``L_out = albedo * (ao * E_sky(n) + vis * E_sun * max(n.l, 0)) / pi
              + vis * E_sun * max(n.l, 0) * D_GGX * F * G / (4 (n.l)(n.v))
              + ao * F(n.v) * L_map(reflect(-v, n), roughness) + emission``

    Args:
        normals: (N, 3) unit surface normals; flipped towards the viewer when they face away (so both sides
            of a thin part shade as front faces: use this for the reverse side of an opened door).
        view_dirs: (N, 3) unit vectors from the surface point *towards the camera*.
        albedo: (N, 3) or (3,) linear diffuse reflectance in [0, 1].
        env: the scene's :class:`EnvMap`, in the frame of ``normals``.
        specular: (N,) or scalar Fresnel reflectance at normal incidence F0 (0.04 dielectric/paint clear
            coat, ~0.08 glass, 0.5-0.9 chrome).
        roughness: (N,) or scalar in [0.02, 1]; GGX alpha = roughness^2.
        sun_visibility: (N,) or scalar in [0, 1], 0 where the sun is shadowed.
        emission: (N, 3), (3,) or scalar linear radiance added (lit lamps).
        ambient_occlusion: (N,) or scalar in [0, 1] scaling the sky terms (cavities, interiors).
    Returns:
        (N, 3) float64 linear radiance.
    """
    n = _normalize(normals)
    v = _normalize(view_dirs)
    N = n.shape[0]
    ndv = np.sum(n * v, axis=1)
    n = np.where(ndv[:, None] < 0, -n, n)
    ndv = np.abs(ndv)
    albedo = _per_point(albedo, N, 3)
    f0 = _per_point(specular, N, 1)
    rough = np.clip(_per_point(roughness, N, 1), 0.02, 1.0)
    vis = _per_point(sun_visibility, N, 1)
    ao = _per_point(ambient_occlusion, N, 1)
    emit = _per_point(emission, N, 3)

    sun = env.sun_direction[None, :]
    ndl = np.clip(n @ env.sun_direction, 0.0, 1.0)
    e_sky = env.irradiance(n)
    diffuse = albedo / np.pi * (ao[:, None] * e_sky + (vis * ndl)[:, None] * env.sun_irradiance[None, :])

    # GGX microfacet specular for the sun (Walter et al. 2007, Schlick-Smith G).
    h = _normalize(sun + v)
    ndh = np.clip(np.sum(n * h, axis=1), 0.0, 1.0)
    vdh = np.clip(np.sum(v * h, axis=1), 0.0, 1.0)
    a2 = (rough**2) ** 2
    D = a2 / (np.pi * (ndh * ndh * (a2 - 1) + 1) ** 2)
    F_sun = f0 + (1 - f0) * (1 - vdh) ** 5
    k = (rough + 1) ** 2 / 8
    G = (ndv / (ndv * (1 - k) + k)) * (ndl / (ndl * (1 - k) + k))
    spec_sun = np.where(ndl > 0, D * F_sun * G / np.maximum(4 * ndl * ndv, 1e-4), 0.0)
    spec_sun = (vis * ndl * np.minimum(spec_sun, 50.0))[:, None] * env.sun_irradiance[None, :]

    # Environment reflection, roughness-attenuated Fresnel (Schlick with a roughness cap).
    refl = 2 * ndv[:, None] * n - v
    F_env = f0 + (np.maximum(1 - rough, f0) - f0) * (1 - ndv) ** 5
    spec_env = (ao * F_env)[:, None] * env.radiance(refl, rough)
    return diffuse + spec_sun + spec_env + emit


def linear_to_srgb(rgb: np.ndarray) -> np.ndarray:
    """Linear float (..., 3) -> uint8 sRGB (clipped to [0, 1] first)."""
    x = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(y * 255.0).astype(np.uint8)


def _srgb_decode(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64) / 255.0
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


#: srgb_to_linear of every uint8 value (uint8 images are decoded by lookup: same values, ~6x faster).
_SRGB_LUT = _srgb_decode(np.arange(256))


def srgb_to_linear(img: np.ndarray) -> np.ndarray:
    """uint8 sRGB (..., 3) -> float32 linear in [0, 1] (other dtypes: values on the same 0-255 scale)."""
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return np.take(_SRGB_LUT, img)
    return _srgb_decode(img)


__all__ = [
    "EnvMap",
    "shade",
    "linear_to_srgb",
    "srgb_to_linear",
    "latlong_directions",
    "directions_to_latlong",
]
