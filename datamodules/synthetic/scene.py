"""Sample one synthetic scene (road, lighting, structures, cars and their states) from a seeded generator."""

from __future__ import annotations

import numpy as np

from augment.parts import PartAnnotation
from augment.shading import EnvMap
from augment.vocab import LIGHT_STATE_PARTS, STATE_ITEMS
from datamodules.synthetic.poses import PoseDistribution, Road, pose_on_road, sample_car_positions, sample_road
from datamodules.synthetic.render import CarAsset, CarInstance, Scene, Structure

# Typical car paint colours (sRGB), most cars white/black/grey/silver as on Chinese roads.
_PAINTS = np.array(
    [
        [235, 235, 232],
        [20, 20, 22],
        [130, 132, 135],
        [185, 187, 190],
        [150, 20, 22],
        [25, 45, 110],
        [60, 80, 140],
        [190, 175, 145],
        [90, 30, 30],
        [40, 70, 50],
    ],
    dtype=np.float64,
)
_PAINT_P = np.array([0.28, 0.2, 0.13, 0.14, 0.06, 0.05, 0.04, 0.04, 0.03, 0.03])


def _srgb_lin(c):
    c = np.asarray(c, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def sample_paint(rng: np.random.Generator) -> np.ndarray:
    c = _PAINTS[rng.choice(len(_PAINTS), p=_PAINT_P)] * rng.uniform(0.9, 1.05, 3)
    return np.clip(_srgb_lin(np.clip(c, 0, 255)), 0.005, 0.85)


def sample_environment(road: Road, rng: np.random.Generator) -> EnvMap:
    elev = np.deg2rad(rng.uniform(15, 65))
    azim = rng.uniform(-np.pi, np.pi)
    sun_road = np.array([np.cos(elev) * np.sin(azim), -np.sin(elev), np.cos(elev) * np.cos(azim)])
    overcast = rng.random() < 0.3
    if overcast:
        return EnvMap.sky(
            road.R @ sun_road,
            rng=rng,
            zenith=(0.55, 0.6, 0.68),
            horizon=(0.8, 0.82, 0.85),
            sun_irradiance=(0.5, 0.5, 0.5),
        )
    return EnvMap.sky(road.R @ sun_road, rng=rng)


def sample_structures(rng: np.random.Generator, road_half_width: float) -> list[Structure]:
    out = []
    for side in (-1, 1):
        z = rng.uniform(0, 12)
        while z < 170:
            w = rng.uniform(8, 25)
            h = rng.uniform(6, 28)
            d = rng.uniform(8, 16)
            x = side * (road_half_width + rng.uniform(4.5, 9) + d / 2)
            tone = rng.uniform(0.25, 0.6) * np.array([1.0, rng.uniform(0.92, 1.0), rng.uniform(0.8, 0.98)])
            out.append(
                Structure(
                    np.array([x, -h / 2 + 0.0, z + w / 2]), np.array([d / 2, h / 2, w / 2]), 0.0, tone, windows=True
                )
            )
            z += w + rng.uniform(1, 8)
        # trees and poles along the pavement
        z = rng.uniform(3, 10)
        while z < 120:
            x = side * (road_half_width + rng.uniform(1.2, 2.2))
            if rng.random() < 0.6:
                out.append(
                    Structure(np.array([x, -1.4, z]), np.array([0.15, 1.4, 0.15]), 0.0, np.array([0.12, 0.09, 0.06]))
                )
                r = rng.uniform(1.2, 2.2)
                out.append(
                    Structure(
                        np.array([x, -2.8 - r, z]),
                        np.array([r, r * 0.9, r]),
                        rng.uniform(0, 1.5),
                        np.array([0.05, 0.12, 0.04]) * rng.uniform(0.7, 1.3),
                    )
                )
            else:
                out.append(
                    Structure(np.array([x, -3.5, z]), np.array([0.08, 3.5, 0.08]), 0.0, np.array([0.35, 0.35, 0.36]))
                )
            z += rng.uniform(8, 20)
    return out


def sample_states(asset: CarAsset, rng: np.random.Generator) -> tuple[dict[str, float], tuple[str, ...]]:
    """Uncommon state of one car: 1-2 opened movable parts and/or one lit light state (never none)."""
    parts: PartAnnotation = asset.parts
    movable = parts.movable()
    opened: dict[str, float] = {}
    lights: tuple[str, ...] = ()
    r = rng.random()
    want_open = movable and r < 0.8
    want_light = r >= 0.55 or not movable
    if want_open:
        for name in rng.choice(movable, size=min(len(movable), 1 + int(rng.random() < 0.3)), replace=False):
            lo, hi = parts.parts[str(name)].angle_range_deg
            # at least a third of the range, so the state is visible
            opened[str(name)] = float(np.deg2rad(rng.uniform(max(lo, hi / 3), hi)))
    if want_light:
        items = [s for s in STATE_ITEMS[6:] if all(p in parts.parts for p in LIGHT_STATE_PARTS[s][:1])]
        if items:
            lights = (str(rng.choice(items)),)
    if not opened and not lights and movable:
        name = str(rng.choice(movable))
        lo, hi = parts.parts[name].angle_range_deg
        opened[name] = float(np.deg2rad(rng.uniform(max(lo, hi / 3), hi)))
    return dict(sorted(opened.items())), lights


def _road_from_real(poses: list[np.ndarray], assets_bottom: float) -> Road:
    from augment.camera import pose_to_rt
    from datamodules.synthetic.poses import road_rotation

    ups, heights = [], []
    for p in poses:
        R, t = pose_to_rt(p)
        up = R @ np.array([0.0, -1.0, 0.0])
        ups.append(up)
        heights.append(-(up @ (t + R @ np.array([0.0, assets_bottom, 0.0]))))
    up = np.mean(ups, axis=0)
    return Road(R=road_rotation(up), camera_height=float(np.median(heights)))


def sample_scene(
    rng: np.random.Generator,
    assets: list[CarAsset],
    K: np.ndarray,
    size: tuple[int, int],
    dist: PoseDistribution,
    uncommon_fraction: float = 0.0,
    cars_per_image: tuple[int, int] = (2, 7),
    real_poses: list[np.ndarray] | None = None,
    background: np.ndarray | None = None,
    stateful: list[bool] | None = None,
) -> Scene:
    """One scene. ``real_poses``: use these poses as they are (one car each, models drawn at random).
    ``stateful[i]``: whether asset i has movable parts/lights and may take an uncommon state."""
    road_half_width = float(rng.choice([7.0, 10.5, 14.0]))
    lane_width = 3.5
    road = _road_from_real(real_poses, 0.75) if real_poses else sample_road(dist, rng)
    env = sample_environment(road, rng)
    structures = sample_structures(rng, road_half_width) if background is None else []
    cars = []
    if real_poses:
        slots = [(None, None, None, p) for p in real_poses]
    else:
        n = int(rng.integers(cars_per_image[0], cars_per_image[1] + 1))
        slots = [(x, z, h, None) for x, z, h in sample_car_positions(dist, rng, n, K, size)]
    for x, z, heading, real in slots:
        a = int(rng.integers(len(assets)))
        asset = assets[a]
        pose = (
            np.asarray(real, dtype=np.float64)
            if real is not None
            else pose_on_road(road, x, z, heading, asset.bottom_y)
        )
        car = CarInstance(asset=asset, pose=pose, paint=sample_paint(rng))
        if uncommon_fraction > 0 and (stateful is None or stateful[a]) and rng.random() < uncommon_fraction:
            car.opened, car.lights = sample_states(asset, rng)
        cars.append(car)
    asphalt = _srgb_lin(np.array([72, 72, 74]) * rng.uniform(0.8, 1.2))
    return Scene(
        K=K,
        size=size,
        road=road,
        env=env,
        cars=cars,
        structures=structures,
        road_half_width=road_half_width,
        lane_width=lane_width,
        asphalt=asphalt,
        noise_seed=int(rng.integers(2**31)),
        background=background,
    )
