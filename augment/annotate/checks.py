"""Plausibility checks of a part annotation against its mesh (issue 4, item 4).

Each check returns figures, not only a verdict, so a person can see how close a model is to failing:

* ``present``: bonnet, trunk, front doors and the four lights exist and are non-empty; back doors both
  or neither (a two-door model reports the doors that exist).
* ``disjoint``: no face in two parts.
* ``mirror``: each left part mirrors its right part across the symmetry plane: mirrored face centroids
  matched within :data:`MIRROR_MATCH_M` for at least :data:`MIRROR_MATCH_FRACTION` of the faces, or the
  ratio of covered surface area (:func:`surface_area`) within :data:`MIRROR_AREA_TOL`; and the left part
  lies on the car's left.
* ``hinge_on_boundary``: the hinge origin within :data:`HINGE_BOUNDARY_M` of the part's boundary edges.
* ``opens_outward``: at 45 degrees the free edge (vertices farthest from the axis) moves along the part's
  outward normal, and at most :data:`PENETRATION_FRACTION` of the part's samples go deeper than
  :data:`PENETRATION_DEPTH` into the visual hull of the rest of the body than they were at rest.
* ``lights``: headlights in the front third-and-beyond of the car, taillights at the rear.
* ``symmetric``: stricter than ``mirror``, on the surface each part covers (:func:`covered_surface`,
  double skins counted once): the reflected centroid of the left part within :data:`SYMMETRIC_CENTROID_M`
  of the right part's, and their covered areas within :data:`SYMMETRIC_AREA_TOL` of each other.
* ``confined``: at least :data:`CONFINED_FRACTION` of the bonnet's area in the front half of the car and
  of the trunk's in the rear half, and at most :data:`SIDE_FRACTION` of either beyond
  :data:`SIDE_LIMIT` of the half width (a lid never runs along the side of the car).

The checks use only the recorded ``frame`` and the mesh; they do not reuse the annotator's landmarks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from augment.annotate.mesh import SilhouetteHull, boundary_edges, face_geometry, point_segment_distance, sample_surface
from augment.camera import rotate_about_hinge
from augment.parts import PartAnnotation

MIRROR_MATCH_M = 0.03
MIRROR_MATCH_FRACTION = 0.8
MIRROR_AREA_TOL = 0.15
HINGE_BOUNDARY_M = 0.03
PENETRATION_DEPTH = 0.03
PENETRATION_FRACTION = 0.03
OPEN_TEST_DEG = 45.0
SYMMETRIC_CENTROID_M = 0.05
SYMMETRIC_AREA_TOL = 0.2
CONFINED_FRACTION = 0.95
SIDE_LIMIT = 0.95
SIDE_FRACTION = 0.02
MIRROR_PAIRS = (
    ("door_fl", "door_fr"),
    ("door_bl", "door_br"),
    ("headlight_left", "headlight_right"),
    ("taillight_left", "taillight_right"),
)
REQUIRED = (
    "bonnet",
    "trunk",
    "door_fl",
    "door_fr",
    "headlight_left",
    "headlight_right",
    "taillight_left",
    "taillight_right",
)


@dataclass
class CheckResult:
    """Verdicts (``passed[name]``) and figures (``figures[name]``) of all checks of one model."""

    model: str
    passed: dict[str, bool] = field(default_factory=dict)
    figures: dict[str, dict] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(self.passed.values())

    def as_record(self) -> dict:
        """The quality record stored as ``checks`` in the annotation file (plain JSON types)."""
        return _plain({"ok": self.ok, "passed": self.passed, "figures": self.figures, "problems": self.problems})


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        return float(value)
    return value


def _canonical(ann: PartAnnotation, vertices: np.ndarray) -> np.ndarray:
    R = np.stack([ann.frame["front"], ann.frame["left"], ann.frame["up"]])
    c = vertices @ R.T
    lo, hi = c.min(0), c.max(0)
    # Symmetry plane and mid-length at the box centre, ground at the lowest point.
    return c - np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])


def check_annotation(ann: PartAnnotation, vertices: np.ndarray, faces: np.ndarray, seed: int = 0) -> CheckResult:
    """Run every check. ``vertices`` (V, 3) model frame metres, ``faces`` (F, 3) 0-based."""
    res = CheckResult(model=ann.model)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    nf = len(faces)
    cv = _canonical(ann, vertices)
    R = np.stack([ann.frame["front"], ann.frame["left"], ann.frame["up"]])
    centroid, normal, area = face_geometry(cv, faces)
    half_len = 0.5 * (cv[:, 0].max() - cv[:, 0].min())
    height = cv[:, 2].max()

    # present
    missing = [n for n in REQUIRED if n not in ann.parts or len(ann.parts[n].faces) == 0]
    back = [n in ann.parts for n in ("door_bl", "door_br")]
    if back[0] != back[1]:
        missing.append("door_bl" if not back[0] else "door_br")
    res.passed["present"] = not missing
    res.figures["present"] = {"parts": len(ann.parts), "missing": missing}
    if missing:
        res.problems.append(f"missing parts: {', '.join(missing)}")

    # disjoint
    counts = np.zeros(nf, dtype=np.int64)
    for p in ann.parts.values():
        np.add.at(counts, p.faces, 1)
    shared = int((counts > 1).sum())
    res.passed["disjoint"] = shared == 0
    res.figures["disjoint"] = {"shared_faces": shared}

    # Outward normals: away from the body's core line (mid length, symmetry plane, lower body).
    core = np.zeros_like(centroid)
    core[:, 0] = np.clip(centroid[:, 0], -0.55 * half_len, 0.55 * half_len)
    core[:, 2] = np.clip(centroid[:, 2], 0.2 * height, 0.45 * height)
    s = np.sign(((centroid - core) * normal).sum(1))
    s[s == 0] = 1
    normal = normal * s[:, None]
    # mirror
    worst = {}
    mirror_ok = True
    for left, right in MIRROR_PAIRS:
        if left not in ann.parts or right not in ann.parts:
            continue
        cl, cr = centroid[ann.parts[left].faces], centroid[ann.parts[right].faces]
        d, _ = cKDTree(cr).query(cl * np.array([1.0, -1.0, 1.0]))
        frac = float(np.mean(d <= MIRROR_MATCH_M))
        ratio = float(
            surface_area(cv, faces, ann.parts[left].faces, normal, area)
            / max(surface_area(cv, faces, ann.parts[right].faces, normal, area), 1e-12)
        )
        sides = bool(cl[:, 1].mean() > 0 > cr[:, 1].mean())
        ok = (frac >= MIRROR_MATCH_FRACTION or abs(ratio - 1.0) <= MIRROR_AREA_TOL) and sides
        worst[f"{left}/{right}"] = {"matched": round(frac, 3), "area_ratio": round(ratio, 3), "sides": sides}
        if not ok:
            mirror_ok = False
            res.problems.append(
                f"{left}/{right} not mirror images (matched {frac:.2f}, area ratio {ratio:.2f}, "
                f"left on left: {sides})"
            )
    res.passed["mirror"] = mirror_ok
    res.figures["mirror"] = worst

    # hinges and opening
    pts, pf = sample_surface(cv, faces, 60000, seed)
    hinge_fig, open_fig = {}, {}
    hinge_ok = open_ok = True
    for name in ann.movable():
        p = ann.parts[name]
        mask = np.zeros(nf, dtype=bool)
        mask[p.faces] = True
        be = boundary_edges(faces, mask)
        origin = _canonical_point(ann, vertices, p.hinge.origin)
        axis = R @ p.hinge.direction
        dist = float(point_segment_distance(origin[None], cv[be[:, 0]], cv[be[:, 1]]).min()) if len(be) else np.inf
        hinge_fig[name] = round(dist, 4)
        if dist > HINGE_BOUNDARY_M:
            hinge_ok = False
            res.problems.append(f"{name}: hinge origin {dist * 100:.1f} cm from the part boundary")
        verts = cv[np.unique(faces[p.faces])]
        rel = verts - origin
        radial = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
        edge = verts[radial >= 0.85 * radial.max()]
        n_out = (normal[mask] * area[mask, None]).sum(0)
        n_out /= max(np.linalg.norm(n_out), 1e-12)
        a = np.radians(OPEN_TEST_DEG)
        outward = float(((rotate_about_hinge(edge, origin, axis, a) - edge) @ n_out).mean())
        in_part = mask[pf]
        hull = SilhouetteHull.build(pts[~in_part])
        ps = pts[in_part]
        rest = np.maximum(hull.depth_inside(ps), 0.0)
        pen = float(np.mean(hull.depth_inside(rotate_about_hinge(ps, origin, axis, a)) > rest + PENETRATION_DEPTH))
        open_fig[name] = {"free_edge_out_m": round(outward, 3), "penetration": round(pen, 4)}
        if outward <= 0 or pen > PENETRATION_FRACTION:
            open_ok = False
            res.problems.append(
                f"{name}: at {OPEN_TEST_DEG:.0f} deg free edge moves {outward:+.3f} m outward, "
                f"{pen:.1%} of it inside the body"
            )
    res.passed["hinge_on_boundary"] = hinge_ok
    res.figures["hinge_on_boundary"] = hinge_fig
    res.passed["opens_outward"] = open_ok
    res.figures["opens_outward"] = open_fig

    # lights
    light_fig = {}
    light_ok = True
    for name in ("headlight_left", "headlight_right", "taillight_left", "taillight_right"):
        if name not in ann.parts:
            continue
        c = centroid[ann.parts[name].faces].mean(0)
        f_rel = float(c[0] / half_len)
        light_fig[name] = round(f_rel, 3)
        front = name.startswith("head")
        ok = f_rel > 0.6 if front else f_rel < -0.6
        ok &= (c[1] > 0) == name.endswith("left")
        if not ok:
            light_ok = False
            res.problems.append(f"{name}: centroid at {f_rel:+.2f} of the half length, L {c[1]:+.2f} m")
    res.passed["lights"] = light_ok
    res.figures["lights"] = light_fig
    _check_symmetric(res, ann, cv, faces, normal, area)
    _check_confined(res, ann, centroid, area, half_width=0.5 * (cv[:, 1].max() - cv[:, 1].min()))
    return res


def _check_symmetric(
    res: CheckResult, ann: PartAnnotation, cv: np.ndarray, faces: np.ndarray, normal: np.ndarray, area: np.ndarray
) -> None:
    figures, ok_all = {}, True
    flip = np.array([1.0, -1.0, 1.0])
    for left, right in MIRROR_PAIRS:
        if left not in ann.parts or right not in ann.parts:
            continue
        a_l, c_l = covered_surface(cv, faces, ann.parts[left].faces, normal, area)
        a_r, c_r = covered_surface(cv, faces, ann.parts[right].faces, normal, area)
        offset = float(np.linalg.norm(c_l * flip - c_r))
        ratio = a_l / max(a_r, 1e-12)
        ok = offset <= SYMMETRIC_CENTROID_M and abs(ratio - 1.0) <= SYMMETRIC_AREA_TOL
        figures[f"{left}/{right}"] = {"centroid_offset_m": round(offset, 4), "area_ratio": round(ratio, 3)}
        if not ok:
            ok_all = False
            res.problems.append(
                f"{left}/{right} not symmetric: reflected centroids {offset * 100:.1f} cm apart "
                f"(<= {SYMMETRIC_CENTROID_M * 100:.0f}), covered areas ratio {ratio:.2f}"
            )
    res.passed["symmetric"] = ok_all
    res.figures["symmetric"] = figures


def _check_confined(
    res: CheckResult, ann: PartAnnotation, centroid: np.ndarray, area: np.ndarray, half_width: float
) -> None:
    figures, ok_all = {}, True
    for name, sign in (("bonnet", 1.0), ("trunk", -1.0)):
        if name not in ann.parts:
            continue
        f = ann.parts[name].faces
        w = area[f] / max(float(area[f].sum()), 1e-12)
        own_half = float(w[sign * centroid[f, 0] > 0].sum())
        side = float(w[np.abs(centroid[f, 1]) > SIDE_LIMIT * half_width].sum())
        ok = own_half >= CONFINED_FRACTION and side <= SIDE_FRACTION
        figures[name] = {"own_half": round(own_half, 4), "beyond_sides": round(side, 4)}
        if not ok:
            ok_all = False
            res.problems.append(
                f"{name}: {own_half:.1%} of its area in its own half of the car, {side:.1%} beyond "
                f"{SIDE_LIMIT:.2f} of the half width"
            )
    res.passed["confined"] = ok_all
    res.figures["confined"] = figures


def covered_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    part_faces: np.ndarray,
    normal: np.ndarray,
    area: np.ndarray,
    cell: float = 0.02,
) -> tuple[float, np.ndarray]:
    """Area (m^2) and (3,) centroid of the surface a part covers, seen along its mean normal: dense
    samples of the part projected on the plane across that normal, counted on a ``cell`` grid, the
    centroid the mean of one sample per covered cell. Layered panels (ApolloCar3D meshes have double
    skins, unevenly on the two sides) count once."""
    sub = faces[part_faces]
    count = int(np.clip(area[part_faces].sum() * 4.0 / cell**2, 200, 200000))
    pts, _ = sample_surface(vertices, sub, count, seed=0)
    n = (normal[part_faces] * area[part_faces, None]).sum(0)
    n /= max(np.linalg.norm(n), 1e-12)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    keys = np.floor(np.stack([pts @ u, pts @ w], axis=1) / cell).astype(np.int64)
    keys -= keys.min(0)
    _, first = np.unique(keys[:, 0] * (int(keys[:, 1].max()) + 1) + keys[:, 1], return_index=True)
    return float(len(first) * cell**2), pts[first].mean(0)


def surface_area(
    vertices: np.ndarray,
    faces: np.ndarray,
    part_faces: np.ndarray,
    normal: np.ndarray,
    area: np.ndarray,
    cell: float = 0.02,
) -> float:
    """Area (m^2) of the surface a part covers (see :func:`covered_surface`)."""
    return covered_surface(vertices, faces, part_faces, normal, area, cell)[0]


def _canonical_point(ann: PartAnnotation, vertices: np.ndarray, point: np.ndarray) -> np.ndarray:
    R = np.stack([ann.frame["front"], ann.frame["left"], ann.frame["up"]])
    c = vertices @ R.T
    lo, hi = c.min(0), c.max(0)
    return R @ point - np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])
