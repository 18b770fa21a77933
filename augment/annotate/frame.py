"""The car's own frame (front, left, up) of a CAD model, established from geometric evidence.

Nothing about the axis convention of the model file is assumed; each axis is decided by a measurement
that is recorded in :attr:`CarFrame.evidence`:

* **length axis**: the model axis with the largest extent.
* **lateral axis**: of the two others, the one across which the mesh is mirror symmetric (median distance
  of mirrored vertices to the nearest vertex).
* **up sign**: a car stands on four tyres near its ends: the slice at one end of the vertical axis that
  leaves the middle third of the length empty is the tyres' (a roof, or a roof box, spans the middle).
  Where neither slice does, the lowest slice (the tyre contact patches) spans nearly the whole track
  width, the highest (the roof) is narrower (tumblehome).
* **front sign**: front-engined cars carry a long bonnet ahead of a raked windshield and a short deck or
  none behind the rear window, so the greenhouse sits rearward: the distance from each end to where the
  centre-line height first reaches the upper greenhouse is larger at the front. The rake of each
  end's glass (windshield flatter than the rear window on hatchbacks/SUVs) is recorded as a second cue.
* **left**: ``up x front``, so (front, left, up) is right-handed and "left" is the car's own left.

The canonical coordinates used by the annotator are ``(F, L, U)``: metres along front, left, up, with
``L = 0`` on the symmetry plane, ``U = 0`` on the ground (lowest point) and ``F = 0`` mid-length.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from augment.annotate.mesh import sample_surface

#: Share of an extreme slice's samples in the middle third of the length below which the slice is the
#: tyres' (a car stands on wheels near its ends; its roof spans the middle).
MAX_TYRE_MIDDLE = 0.05


class FrameError(ValueError):
    """The geometry does not look like a car standing on wheels (no consistent frame found)."""


@dataclass
class CarFrame:
    """The car's own axes as unit vectors of the model frame, and the canonical origin.

    Attributes:
        front, left, up: (3,) float64 unit vectors, model frame; (front, left, up) is right-handed.
        origin: (3,) float64 model-frame point with canonical coordinates (0, 0, 0).
        evidence: the measurements that decided each axis (metres / ratios), for the record.
    """

    front: np.ndarray
    left: np.ndarray
    up: np.ndarray
    origin: np.ndarray
    evidence: dict = field(default_factory=dict)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) rows front, left, up: ``canonical = (v - origin) @ rotation.T``."""
        return np.stack([self.front, self.left, self.up])

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) model frame -> (N, 3) canonical ``(F, L, U)`` metres."""
        return (np.asarray(points, dtype=np.float64) - self.origin) @ self.rotation.T

    def to_model(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) canonical ``(F, L, U)`` -> (N, 3) model frame."""
        return np.asarray(points, dtype=np.float64) @ self.rotation + self.origin

    def directions_to_model(self, d: np.ndarray) -> np.ndarray:
        """(N, 3) or (3,) canonical direction(s) -> model frame."""
        return np.asarray(d, dtype=np.float64) @ self.rotation

    def as_dict(self) -> dict[str, np.ndarray]:
        return {"front": self.front.copy(), "left": self.left.copy(), "up": self.up.copy()}


def _mirror_error(vertices: np.ndarray, tree: cKDTree, centre: np.ndarray, axis: int) -> float:
    m = vertices.copy()
    m[:, axis] = 2 * centre[axis] - m[:, axis]
    d, _ = tree.query(m)
    return float(np.median(d))


def centre_line_profile(points: np.ndarray, half_width: float, bin_size: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Highest ``U`` of canonical samples within the central strip (|L| < 0.3 half width) per ``F`` bin.

    Returns bin centres (B,) and heights (B,) (NaN where the strip is empty), metres.
    """
    strip = points[np.abs(points[:, 1]) < 0.3 * half_width]
    edges = np.arange(points[:, 0].min(), points[:, 0].max() + bin_size, bin_size)
    idx = np.clip(np.digitize(strip[:, 0], edges) - 1, 0, len(edges) - 2)
    h = np.full(len(edges) - 1, -np.inf)
    np.maximum.at(h, idx, strip[:, 2])
    h[~np.isfinite(h)] = np.nan
    return 0.5 * (edges[:-1] + edges[1:]), h


def _end_lengths(centres: np.ndarray, h: np.ndarray, level: float) -> tuple[float, float]:
    """Distance from the +F end and from the -F end to the first bin whose height reaches ``level``."""
    above = np.nonzero(np.nan_to_num(h, nan=-np.inf) >= level)[0]
    if len(above) == 0:
        raise FrameError("centre-line profile never reaches the greenhouse level")
    return float(centres[-1] - centres[above[-1]]), float(centres[above[0]] - centres[0])


def _glass_rake(centres: np.ndarray, h: np.ndarray, top: float, ground: float, sign: int) -> float:
    """Mean slope |dU/dF| of the centre-line profile between 75% and 95% of the height, at one end."""
    lo, hi = ground + 0.75 * (top - ground), ground + 0.95 * (top - ground)
    hh = np.nan_to_num(h, nan=-np.inf)
    order = np.arange(len(centres))[::-1] if sign > 0 else np.arange(len(centres))
    # walk from the end inwards; take the first crossing of each level
    f_lo = f_hi = None
    for i in order:
        if f_lo is None and hh[i] >= lo:
            f_lo = centres[i]
        if hh[i] >= hi:
            f_hi = centres[i]
            break
    if f_lo is None or f_hi is None or abs(f_hi - f_lo) < 1e-6:
        return float("inf")
    return float((hi - lo) / abs(f_hi - f_lo))


def estimate_frame(vertices: np.ndarray, faces: np.ndarray, seed: int = 0) -> CarFrame:
    """Establish front, left and up of a car mesh from its geometry (see the module docstring).

    Args:
        vertices: (V, 3) model frame, metres. faces: (F, 3) 0-based.
    Returns:
        :class:`CarFrame`. Raises :class:`FrameError` if the mesh does not look like a car.
    """
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(0), v.max(0)
    centre = 0.5 * (lo + hi)
    extent = hi - lo
    length_axis = int(np.argmax(extent))
    others = [a for a in range(3) if a != length_axis]
    tree = cKDTree(v)
    sym = {a: _mirror_error(v, tree, centre, a) for a in others}
    lateral_axis = min(others, key=lambda a: sym[a])
    vertical_axis = max(others, key=lambda a: sym[a])
    evidence: dict = {
        "extent_m": [round(float(x), 4) for x in extent],
        "length_axis": length_axis,
        "mirror_error_m": {str(a): round(sym[a], 4) for a in others},
        "lateral_axis": lateral_axis,
    }
    e = np.eye(3)
    pts, _ = sample_surface(v, faces, 40000, seed)
    # Up sign: lateral spread of the lowest vs the highest 6% of the height.
    h = pts[:, vertical_axis]
    band = 0.06 * extent[vertical_axis]
    low = pts[h < lo[vertical_axis] + band, lateral_axis]
    high = pts[h > hi[vertical_axis] - band, lateral_axis]
    spread_low = float(np.percentile(low, 99) - np.percentile(low, 1)) if len(low) > 20 else 0.0
    spread_high = float(np.percentile(high, 99) - np.percentile(high, 1)) if len(high) > 20 else 0.0
    evidence["lateral_spread_lowest_m"] = round(spread_low, 4)
    evidence["lateral_spread_highest_m"] = round(spread_high, 4)
    # Second cue: the tyres leave the middle third of the length empty, a roof (or a roof box) does not.
    along = pts[:, length_axis] - centre[length_axis]
    middle = np.abs(along) < extent[length_axis] / 6
    mid_low = float(middle[h < lo[vertical_axis] + band].mean()) if len(low) > 20 else 0.0
    mid_high = float(middle[h > hi[vertical_axis] - band].mean()) if len(high) > 20 else 0.0
    evidence["middle_third_lowest"] = round(mid_low, 4)
    evidence["middle_third_highest"] = round(mid_high, 4)
    wheels_low = mid_low < MAX_TYRE_MIDDLE <= mid_high
    wheels_high = mid_high < MAX_TYRE_MIDDLE <= mid_low
    if wheels_low or wheels_high:
        low_is_down = wheels_low
        evidence["up_cue"] = "tyres: the lowest slice leaves the middle third of the length empty"
    elif abs(spread_low - spread_high) >= 0.05 * extent[lateral_axis]:
        low_is_down = spread_low > spread_high
        evidence["up_cue"] = "lateral spread: tyres span the track, the roof is narrower"
    else:
        raise FrameError(
            f"cannot tell up from down: lateral spread of lowest {spread_low:.3f} m vs highest "
            f"{spread_high:.3f} m slice, middle-third share {mid_low:.2f} vs {mid_high:.2f}"
        )
    up = e[vertical_axis] * (1.0 if low_is_down else -1.0)
    # Provisional canonical coordinates with +F along +length axis, to measure the profile.
    f0 = e[length_axis]
    left0 = np.cross(up, f0)
    ground = float(np.min(v @ up))
    origin = centre - np.dot(centre, up) * up + ground * up
    c = (pts - origin) @ np.stack([f0, left0, up]).T
    half_width = 0.5 * extent[lateral_axis]
    centres, prof = centre_line_profile(c, half_width)
    top = float(np.nanmax(prof))
    level = 0.8 * top
    len_pos, len_neg = _end_lengths(centres, prof, level)
    rake_pos = _glass_rake(centres, prof, top, 0.0, +1)
    rake_neg = _glass_rake(centres, prof, top, 0.0, -1)
    evidence["end_to_greenhouse_m"] = {"+": round(len_pos, 4), "-": round(len_neg, 4)}
    evidence["glass_rake_dU_dF"] = {"+": round(rake_pos, 3), "-": round(rake_neg, 3)}
    if abs(len_pos - len_neg) < 0.05:
        raise FrameError(
            f"cannot tell front from back: the greenhouse is centred (ends {len_pos:.3f} m "
            f"and {len_neg:.3f} m from the {level:.2f} m level)"
        )
    sign = 1.0 if len_pos > len_neg else -1.0
    front = f0 * sign
    left = np.cross(up, front)
    evidence["front_cue"] = "longer bonnet+windshield run ahead of the greenhouse"
    evidence["rake_agrees"] = bool((rake_pos < rake_neg) == (sign > 0))
    return CarFrame(front=front, left=left, up=up, origin=origin, evidence=evidence)
