"""Car pose distribution of the synthetic world, fitted to real ApolloCar3D poses.

What the real poses show (25 car_poses files of the devkit's sample, 126 cars; reproduced by
:func:`fit_pose_distribution`): the cars' up vector in the camera frame is ``(0.053, -0.982, 0.179)`` with
a spread of 0.02, i.e. the road is seen with the camera pitched ~0.18 rad down (this is ``pose[0]`` ~0.15,
the "roll" about camera x) and rolled ~0.05 rad; the car centres lie on a plane ``y = 0.053 x + 0.173 z +
1.16`` (rms 0.25 m); headings relative to the road (``pose[1]``, about camera y, after the devkit's
``yaw ~ -pi`` flip) cluster at 0 (driving away, std ~0.07), a second mode near -0.75 rad (parked at an
angle), and a few oncoming cars (~pi); lateral offsets x/z in [-0.09, 0.18] (5-95 %).

Road frame: x right, y down (towards the road), z forward, origin at the camera; the road is the plane
``y = camera_height``. ``R_road`` maps road to camera coordinates. A car with heading ``psi`` (right-hand
about road-down, so positive turns its front to the right) has ``R_g = R_road @ Ry(psi)``: the synthetic
model frame (x right, y down, z front; see ``cars.py``) is the road frame for ``psi = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from augment.camera import euler_to_rotation, pose_to_rt, rt_to_pose


@dataclass
class PoseDistribution:
    """Parameters of the scene/pose sampler (angles in radians, lengths in metres)."""

    up_mean: tuple[float, float, float] = (0.053, -0.982, 0.179)  # road up in the camera frame
    up_std: float = 0.02
    camera_height: float = 1.86
    camera_height_std: float = 0.08
    # heading mixture: (weight, mean, std)
    heading_modes: tuple[tuple[float, float, float], ...] = (
        (0.76, -0.04, 0.08),
        (0.14, -0.72, 0.12),
        (0.06, 0.8, 0.15),
        (0.04, np.pi, 0.15),
    )
    uniform_heading_fraction: float = 0.25  # extra viewpoint diversity, not in the real data
    lateral_mean: float = 2.4
    lateral_std: float = 5.0
    distance_range: tuple[float, float] = (5.0, 50.0)
    real_poses: list[np.ndarray] = field(default_factory=list)  # used as they are when given


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def car_frames(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Up, front (camera frame) and centre of (N, 6) poses, for the model frame of ``cars.py``."""
    ups, fronts, centres = [], [], []
    for p in poses:
        R, t = pose_to_rt(p)
        ups.append(R @ [0.0, -1.0, 0.0])
        fronts.append(R @ [0.0, 0.0, 1.0])
        centres.append(t)
    return np.array(ups), np.array(fronts), np.array(centres)


def load_real_poses(poses_dir: str | Path) -> list[list[np.ndarray]]:
    """All car_poses/*.json of a folder, sorted by file name: a list (per image) of (6,) poses."""
    from datamodules.apollocar3d import load_car_poses

    files = sorted(Path(poses_dir).glob("*.json"))
    if not files:
        raise FileNotFoundError(f"{poses_dir}: no car_poses *.json files")
    return [[c.pose for c in load_car_poses(f)] for f in files]


def fit_pose_distribution(poses: np.ndarray) -> dict:
    """Statistics of (N, 6) real poses that :class:`PoseDistribution` encodes (for checking the defaults)."""
    ups, fronts, centres = car_frames(poses)
    up = _unit(ups.mean(0))
    heading = np.arctan2(fronts[:, 0], fronts[:, 2])
    A = np.c_[centres[:, 0], centres[:, 2], np.ones(len(centres))]
    plane, *_ = np.linalg.lstsq(A, centres[:, 1], rcond=None)
    return {
        "up_mean": up,
        "up_std": float(ups.std(0).max()),
        "heading": heading,
        "plane": plane,
        "lateral_over_depth": centres[:, 0] / centres[:, 2],
    }


def road_rotation(up_cam: np.ndarray) -> np.ndarray:
    """(3, 3) ``R_road``: road (x right, y down, z forward) -> camera, for the road's up vector in camera."""
    down = -_unit(up_cam)
    fwd = _unit(np.array([0.0, 0.0, 1.0]) - down[2] * down)
    right = np.cross(down, fwd)
    return np.column_stack([right, down, fwd])


@dataclass
class Road:
    """One image's road: ``R_road`` (3, 3) and the camera height above the road (metres)."""

    R: np.ndarray
    camera_height: float

    def to_camera(self, xz_road: np.ndarray) -> np.ndarray:
        """(N, 2) road-plane (lateral, forward) -> (N, 3) camera-frame points on the road."""
        xz = np.atleast_2d(xz_road)
        P = np.column_stack([xz[:, 0], np.full(len(xz), self.camera_height), xz[:, 1]])
        return P @ self.R.T

    def from_camera(self, points_cam: np.ndarray) -> np.ndarray:
        """(N, 3) camera -> (N, 3) road coordinates (y = camera_height on the road)."""
        return np.asarray(points_cam) @ self.R


def sample_road(dist: PoseDistribution, rng: np.random.Generator) -> Road:
    up = _unit(np.asarray(dist.up_mean) + rng.normal(0, dist.up_std, 3) * np.array([1.0, 0.0, 1.0]))
    return Road(R=road_rotation(up), camera_height=float(dist.camera_height + rng.normal(0, dist.camera_height_std)))


def sample_heading(dist: PoseDistribution, rng: np.random.Generator) -> float:
    if rng.random() < dist.uniform_heading_fraction:
        return float(rng.uniform(-np.pi, np.pi))
    w = np.array([m[0] for m in dist.heading_modes])
    k = rng.choice(len(w), p=w / w.sum())
    _, mu, sd = dist.heading_modes[k]
    return float(np.angle(np.exp(1j * rng.normal(mu, sd))))


def pose_on_road(road: Road, lateral: float, forward: float, heading: float, bottom_y: float) -> np.ndarray:
    """(6,) ApolloCar3D pose of a car standing on the road at (lateral, forward) with ``heading``.

    ``bottom_y``: the model's wheel-bottom y (model y is down, so its maximum); the bottom touches the road.
    """
    R_g = road.R @ euler_to_rotation(0.0, heading, 0.0)
    ground = road.to_camera(np.array([[lateral, forward]]))[0]
    t = ground - R_g @ np.array([0.0, bottom_y, 0.0])
    return rt_to_pose(R_g, t)


def _cars_clash(a: tuple[float, float, float], b: tuple[float, float, float], min_gap: tuple[float, float]) -> bool:
    """Whether two cars at (lateral, forward, heading) on the road overlap."""
    (xa, za, ha), (xb, zb, hb) = a, b
    if abs(np.sin(ha)) < 0.3 and abs(np.sin(hb)) < 0.3:  # cars in lanes: boxes of ~2 x 5 m
        return abs(xa - xb) < min_gap[0] and abs(za - zb) < min_gap[1]
    return bool(np.hypot(xa - xb, za - zb) < 5.4)  # any orientation: discs around ~5 m cars


def sample_car_positions(
    dist: PoseDistribution,
    rng: np.random.Generator,
    n: int,
    K: np.ndarray,
    size: tuple[int, int],
    min_gap: tuple[float, float] = (2.3, 5.6),
    max_tries: int = 200,
) -> list[tuple[float, float, float]]:
    """Up to ``n`` (lateral, forward, heading) triples on the road, in view and not overlapping."""
    W, H = size
    lo, hi = dist.distance_range
    out: list[tuple[float, float, float]] = []
    for _ in range(max_tries):
        if len(out) >= n:
            break
        # distance: denser near than far, like a road scene (uniform in 1/z between the bounds)
        z = 1.0 / rng.uniform(1.0 / hi, 1.0 / lo)
        x = float(np.clip(rng.normal(dist.lateral_mean, dist.lateral_std), -14.0, 14.0))
        u = K[0, 0] * x / z + K[0, 2]
        if not (-0.15 * W < u < 1.15 * W):
            continue
        candidate = (x, z, sample_heading(dist, rng))
        if any(_cars_clash(candidate, other, min_gap) for other in out):
            continue
        out.append(candidate)
    return out
