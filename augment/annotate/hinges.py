"""Hinge axes of the movable parts, their sign and their opening range.

* doors: vertical axis through the front-most boundary vertex of the lower door panel (front edge);
* bonnet: lateral axis through the rear-most boundary vertex near the centre line (windshield edge);
* trunk lid: lateral axis through the front-most boundary vertex (rear-glass edge); tailgate: through the
  highest boundary vertex (roof edge).

The sign is chosen numerically: a small positive rotation must move the part's free edge (its vertices
farthest from the axis) along the part's outward normal. The range starts at the default (doors 70,
bonnet 60, trunk 80 degrees) and shrinks in 5 degree steps while the opened part would pass through the
rest of the body (:func:`penetration`).
"""

from __future__ import annotations

import numpy as np

from augment.annotate.frame import CarFrame
from augment.annotate.mesh import SilhouetteHull, boundary_edges
from augment.camera import rotate_about_hinge
from augment.parts import Hinge, Part

DEFAULT_RANGE_DEG = {"bonnet": 60.0, "trunk": 80.0, "door_fl": 70.0, "door_fr": 70.0, "door_bl": 70.0, "door_br": 70.0}
#: A sample of an opened part deeper than this inside the body's hull penetrates (metres).
PENETRATION_DEPTH = 0.03
#: Largest fraction of an opened part's samples allowed to penetrate.
PENETRATION_FRACTION = 0.03
#: Free edge: part vertices at least this fraction of the part's largest distance from the axis.
FREE_EDGE_FRACTION = 0.85
#: A door axis leans inward like the door's front edge, but at most this far from vertical (real door
#: hinge axes are within a few degrees of vertical; the window frame leans much more).
MAX_DOOR_TILT_DEG = 6.0


def part_mask(num_faces: int, faces: np.ndarray) -> np.ndarray:
    m = np.zeros(num_faces, dtype=bool)
    m[faces] = True
    return m


def outward_normal(mv, mask: np.ndarray) -> np.ndarray:
    """(3,) area-weighted mean of the part's oriented face normals, unit length (canonical frame)."""
    n = (mv.normal[mask] * mv.area[mask, None]).sum(0)
    return n / max(np.linalg.norm(n), 1e-12)


def free_edge(points: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Indices of the points farthest from the axis (>= FREE_EDGE_FRACTION of the maximum)."""
    d = points - origin
    radial = np.linalg.norm(d - np.outer(d @ direction, direction), axis=1)
    return np.nonzero(radial >= FREE_EDGE_FRACTION * radial.max())[0]


def penetration(moved: np.ndarray, hull: SilhouetteHull, rest_depth: np.ndarray) -> float:
    """Fraction of moved part samples that went deeper into the body hull than they were at rest
    (``rest_depth``, from :meth:`SilhouetteHull.depth_inside` of the unmoved samples, clipped at 0) by
    more than :data:`PENETRATION_DEPTH`. Relative to rest, so layered panels of the mesh do not count."""
    return float(np.mean(hull.depth_inside(moved) > np.maximum(rest_depth, 0.0) + PENETRATION_DEPTH))


def _origin_and_axis(name: str, verts: np.ndarray, bverts: np.ndarray, tailgate: bool) -> tuple[np.ndarray, np.ndarray]:
    if name.startswith("door"):
        # The axis leans inward like the door's front edge from the lower panel up to the window frame,
        # clipped to MAX_DOOR_TILT_DEG.
        lo, hi = verts[:, 2].min(), verts[:, 2].max()
        low = bverts[(bverts[:, 2] >= lo + 0.1 * (hi - lo)) & (bverts[:, 2] <= lo + 0.4 * (hi - lo))]
        high = bverts[bverts[:, 2] >= lo + 0.7 * (hi - lo)]
        if len(low) == 0:
            low = bverts
        p0 = low[np.argmax(low[:, 0])]
        axis = np.array([0.0, 0.0, 1.0])
        if len(high):
            p1 = high[np.argmax(high[:, 0])]
            # Only the inward lean (L-U plane): the front edge's rearward rake along the A/B pillar
            # is the window frame's shape, not the hinge's.
            d = np.array([0.0, p1[1] - p0[1], p1[2] - p0[2]])
            lean = np.arctan2(d[1], max(d[2], 1e-9))
            lean = float(np.clip(lean, -np.radians(MAX_DOOR_TILT_DEG), np.radians(MAX_DOOR_TILT_DEG)))
            axis = np.array([0.0, np.sin(lean), np.cos(lean)])
        # Through the front-most boundary vertex of the whole part, so that no part of the door lies
        # ahead of the axis (it would swing into the body).
        return bverts[np.argmax(bverts[:, 0])], axis
    axis = np.array([0.0, 1.0, 0.0])
    if name == "bonnet":
        edge = bverts[bverts[:, 0] <= bverts[:, 0].min() + 0.03]
    elif tailgate:
        edge = bverts[bverts[:, 2] >= bverts[:, 2].max() - 0.03]
    else:
        edge = bverts[bverts[:, 0] >= bverts[:, 0].max() - 0.03]
    return edge[np.argmin(np.abs(edge[:, 1]))], axis


def fit_hinges(parts: dict[str, Part], mv, frame: CarFrame, tailgate: bool | None = None) -> dict:
    """Set ``hinge`` and ``angle_range_deg`` of every movable part in ``parts`` (in place, model frame).

    Args:
        parts: part name -> :class:`Part` (faces set). mv: the canonical ``MeshView`` of the model.
        frame: its :class:`CarFrame`. tailgate: trunk is a tailgate (default: from the landmarks).
    Returns:
        Per part diagnostics: opening range found and penetration fraction at its end.
    """
    nf = len(mv.faces)
    if tailgate is None:
        tailgate = mv.landmarks.boot_deck_length <= 0
    info = {}
    for name, part in parts.items():
        if part.kind != "movable":
            continue
        mask = part_mask(nf, part.faces)
        be = boundary_edges(mv.faces, mask)
        bverts = mv.vertices[np.unique(be)] if len(be) else mv.vertices[np.unique(mv.faces[mask])]
        verts = mv.vertices[np.unique(mv.faces[mask])]
        origin, axis = _origin_and_axis(name, verts, bverts, tailgate)
        # Sign: a small positive turn must move the free edge outward.
        n_out = outward_normal(mv, mask)
        edge = verts[free_edge(verts, origin, axis)]
        moved = rotate_about_hinge(edge, origin, axis, np.radians(10.0))
        if float(((moved - edge) @ n_out).mean()) < 0:
            axis = -axis
        # Range: shrink while the opened part passes through the rest of the body.
        in_part = mask[mv.sample_face]
        hull = SilhouetteHull.build(mv.samples[~in_part])
        part_samples = mv.samples[in_part]
        hi = DEFAULT_RANGE_DEG[name]
        rest = hull.depth_inside(part_samples)
        pen = 0.0
        while hi > 5.0:
            pen = max(
                penetration(rotate_about_hinge(part_samples, origin, axis, np.radians(a)), hull, rest)
                for a in np.arange(15.0, hi + 1e-6, 15.0).tolist() + [hi]
            )
            if pen <= PENETRATION_FRACTION:
                break
            hi -= 5.0
        part.hinge = Hinge(origin=frame.to_model(origin[None])[0], direction=frame.directions_to_model(axis))
        part.angle_range_deg = (0.0, float(hi))
        info[name] = {"max_deg": float(hi), "penetration": round(pen, 4)}
    return info
