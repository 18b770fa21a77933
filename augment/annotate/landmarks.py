"""Landmarks of a car body in canonical coordinates ``(F, L, U)`` (see ``augment.annotate.frame``).

Measured from area-uniform surface samples: wheels (axle positions, radius), the centre-line height
profile (roof, windshield base = cowl, bonnet front edge, rear window base, boot deck), the belt line.
All values are metres in the canonical frame (front +F, left +L, up +U, ground at U = 0).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from augment.annotate.frame import FrameError, centre_line_profile

#: Slope |dU/dF| below which the centre-line profile counts as a deck (bonnet, boot) rather than glass.
DECK_SLOPE = 0.3
#: A boot deck shorter than this (metres) means the car has a tailgate (hatchback, SUV, MPV).
MIN_BOOT_DECK = 0.25


@dataclass
class Landmarks:
    front_end: float  # F of the front-most surface point
    rear_end: float  # F of the rear-most point
    half_width: float  # max |L|
    height: float  # max U
    front_axle: float  # F of the front wheel centre
    rear_axle: float  # F of the rear wheel centre
    wheel_radius: float
    roof_front: float  # F where the roof (within 5 cm of the top) ends towards the front
    roof_rear: float
    cowl: float  # F of the windshield base (rear edge of the bonnet)
    cowl_height: float
    bonnet_front: float  # F of the bonnet's front edge (where the fascia drops)
    bonnet_front_height: float
    rear_glass_base: float  # F where the rear glass meets the boot deck (sedans) or the tailgate top
    deck_height: float  # U of the boot deck (sedans) or of the tailgate's top edge
    boot_deck_length: float  # 0 for tailgate cars
    belt_height: float  # U of the side windows' lower edge

    def as_dict(self) -> dict:
        return {k: round(float(v), 4) for k, v in asdict(self).items()}


def _smooth(h: np.ndarray) -> np.ndarray:
    """Fill NaN bins by interpolation and apply a 3-tap median (kills single-bin spikes)."""
    h = h.copy()
    ok = np.isfinite(h)
    if ok.sum() < 3:
        raise FrameError("centre-line profile is empty")
    idx = np.arange(len(h))
    h[~ok] = np.interp(idx[~ok], idx[ok], h[ok])
    p = np.pad(h, 1, mode="edge")
    return np.median(np.stack([p[:-2], p[1:-1], p[2:]]), axis=0)


def _wheel(points: np.ndarray, side_axle: float, base: float = 0.0) -> float:
    """Radius from the chord of the tyre contact region: at height U above the tyre's contact level
    ``base`` the chord half-length c gives ``r = (c^2 + U^2) / (2 U)``; the median over heights 3-18 cm is
    robust to the arch and sills."""
    near = points[np.abs(points[:, 0] - side_axle) < 0.5]
    ests = []
    for u in np.arange(0.03, 0.18, 0.015):
        band = near[(near[:, 2] >= base + u) & (near[:, 2] < base + u + 0.015)]
        if len(band) < 5:
            continue
        c = np.percentile(np.abs(band[:, 0] - side_axle), 98)
        uu = u + 0.0075
        ests.append((c * c + uu * uu) / (2 * uu))
    if not ests:
        raise FrameError(f"no tyre found near F = {side_axle:.2f} m")
    return float(np.median(ests))


#: Tyre contact patches of one axle may sit this far above the lowest point of the mesh (metres): CAD
#: models are not always levelled, and some have their rear wheels raised or a sagging front spoiler.
MAX_CONTACT_LIFT = 0.15
#: Only the outer surface (|L| above this fraction of the half width) holds tyres; under-body parts near
#: the centre line (exhausts, tow hooks, spoilers) never count as contact patches.
TYRE_MIN_LATERAL = 0.4


def find_axles(points: np.ndarray, half_width: float) -> tuple[float, float, float, float]:
    """Front and rear axle positions ``F`` and each axle's contact level ``U`` (metres).

    Each half of the length is searched on its own: its contact patches are the outer-surface samples
    within 3 cm of that half's own lowest outer point, which must lie within
    :data:`MAX_CONTACT_LIFT` of the ground. Returns ``(front_axle, rear_axle, front_base, rear_base)``.
    """
    F, L, U = points[:, 0], points[:, 1], points[:, 2]
    outer = points[np.abs(L) > TYRE_MIN_LATERAL * half_width]
    mid = 0.5 * (F.min() + F.max())
    found = []
    for name, half in (("front", outer[outer[:, 0] > mid]), ("rear", outer[outer[:, 0] <= mid])):
        if len(half) < 5:
            raise FrameError(f"no outer surface in the {name} half of the length")
        base = float(half[:, 2].min())
        if base > U.min() + MAX_CONTACT_LIFT:
            raise FrameError(
                f"no tyre contact patches in the {name} half: its lowest outer point is "
                f"{base - U.min():.3f} m above the ground (at most {MAX_CONTACT_LIFT} m expected)"
            )
        contact = half[half[:, 2] < base + 0.03]
        if len(contact) < 5:
            raise FrameError(f"expected tyre contact patches in the {name} half, found {len(contact)} samples")
        found.append((float(np.median(contact[:, 0])), base))
    (front_axle, front_base), (rear_axle, rear_base) = found
    return front_axle, rear_axle, front_base, rear_base


def find_landmarks(points: np.ndarray, bin_size: float = 0.05) -> Landmarks:
    """Landmarks from canonical surface samples ``points`` (N, 3) (dense, e.g. 60k)."""
    F, L, U = points[:, 0], points[:, 1], points[:, 2]
    half_width = float(np.percentile(np.abs(L), 99.9))
    height = float(U.max())
    front_axle, rear_axle, front_base, rear_base = find_axles(points, half_width)
    side = points[np.abs(L) > 0.5 * half_width]
    radius = 0.5 * (_wheel(side, front_axle, front_base) + _wheel(side, rear_axle, rear_base))

    centres, h = centre_line_profile(points, half_width, bin_size)
    h = _smooth(h)
    top = float(h.max())
    roof = np.nonzero(h >= top - 0.05)[0]
    i_rf, i_rr = int(roof.max()), int(roof.min())
    slope = np.gradient(h, bin_size)  # dU/dF
    # Windshield: walking forward from the roof the height falls steeply; the cowl is where it flattens.
    i = i_rf
    while i < len(h) - 1 and not (-slope[i] < DECK_SLOPE and h[i] < top - 0.2):
        i += 1
    i_cowl = i
    # Bonnet front edge: walking on, where the fascia drops away.
    while i < len(h) - 1 and -slope[i] < 1.0:
        i += 1
    i_bf = max(i - 1, i_cowl)
    # Rear: walking backward from the roof; a sedan's rear glass flattens into a boot deck.
    j = i_rr
    while j > 0 and not (slope[j] < DECK_SLOPE and h[j] < top - 0.2):
        j -= 1
    k = j
    while k > 0 and slope[k] < 1.0:
        k -= 1
    deck_len = float(centres[j] - centres[k]) if j > 0 else 0.0
    if deck_len >= MIN_BOOT_DECK and h[j] > 0.5 * top:
        rear_glass_base, deck_height = float(centres[j]), float(h[j])
    else:
        deck_len = 0.0
        rear_glass_base, deck_height = float(centres[i_rr]), float(h[i_rr])
    # Belt line: the sides run near full width up to the belt, then the glass leans inward.
    # (Door section only, clear of the mirrors ahead of the front doors.)
    between = points[(front_axle - radius - 0.4 > F) & (rear_axle + radius + 0.2 < F)]
    ub = np.arange(radius, height, 0.025)
    width = np.array(
        [
            np.abs(between[(between[:, 2] >= u) & (between[:, 2] < u + 0.025), 1]).max()
            if np.any((between[:, 2] >= u) & (between[:, 2] < u + 0.025))
            else np.nan
            for u in ub
        ]
    )
    wmax = np.nanmax(width)
    below = np.nonzero(np.nan_to_num(width, nan=0.0) >= wmax - 0.04)[0]
    belt = float(ub[below.max()] + 0.025) if len(below) else 0.6 * height
    return Landmarks(
        front_end=float(F.max()),
        rear_end=float(F.min()),
        half_width=half_width,
        height=height,
        front_axle=front_axle,
        rear_axle=rear_axle,
        wheel_radius=radius,
        roof_front=float(centres[i_rf]),
        roof_rear=float(centres[i_rr]),
        cowl=float(centres[i_cowl]),
        cowl_height=float(h[i_cowl]),
        bonnet_front=float(centres[i_bf]),
        bonnet_front_height=float(h[i_bf]),
        rear_glass_base=rear_glass_base,
        deck_height=deck_height,
        boot_deck_length=deck_len,
        belt_height=belt,
    )
