"""Procedural car CAD models in the ApolloCar3D model frame, with their 10 parts known by construction.

Model frame (established from the real ApolloCar3D models and poses, see ``tests/test_synthetic_cars.py``):
x is the car's right (its left is ``-x``), y points **down** (wheels touch the ground at ``y = +max``),
z points to the car's **front**; metres, bounding box centred on the origin like the real models. With this
frame the devkit's pose convention (``augment.camera.model_to_camera``) puts a car upright on the road.

A body is a loft: rings (closed cross-section loops) along z, each ring built from five segments per side
(floor, rocker, lower side, greenhouse, roof) so every part boundary falls on ring/segment edges. Door,
bonnet and trunk boundaries are cut lines: the part gets its own vertices and its rim is inset by
``GAP`` metres, so an opened part reveals a hole into the (inward-facing) body and the interior.

Materials are per face (:data:`MATERIALS`); back faces render as interior trim (see ``render.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augment.camera import axis_angle_rotation
from augment.parts import Hinge, Part, PartAnnotation
from augment.vocab import PART_NAMES
from datamodules.apollocar3d import CarModel

#: Per-face material ids.
MATERIALS: tuple[str, ...] = ("paint", "glass", "tyre", "rim", "headlight", "taillight", "plastic", "interior")
MAT = {name: i for i, name in enumerate(MATERIALS)}

#: Car's own frame in the ApolloCar3D model frame (the ``frame`` of ``vusnet-parts/1`` files).
MODEL_FRAME = {"front": np.array([0.0, 0.0, 1.0]), "left": np.array([-1.0, 0.0, 0.0]), "up": np.array([0.0, -1.0, 0.0])}

#: Width of a cut line (door gap), metres.
GAP = 0.012

BODY_KINDS: tuple[str, ...] = ("sedan", "hatchback", "suv")
CAR_TYPE = {"sedan": "3x", "hatchback": "2x", "suv": "SUV"}

# Side profile h_top(s), s = 0 rear .. 1 front, h in units of the roof height; the landmarks name where the
# windshield base (ws), roof front/back (rf, rb) and rear window base (rw) are.
_PROFILES = {
    "sedan": dict(
        top=[
            (0.0, 0.68),
            (0.04, 0.70),
            (0.22, 0.72),
            (0.30, 0.97),
            (0.40, 1.0),
            (0.60, 1.0),
            (0.74, 0.70),
            (0.96, 0.60),
            (1.0, 0.56),
        ],
        rw=0.22,
        rb=0.40,
        rf=0.60,
        ws=0.74,
        length=(4.4, 5.0),
        height=(1.40, 1.50),
    ),
    "hatchback": dict(
        top=[(0.0, 0.66), (0.03, 0.80), (0.16, 1.0), (0.55, 1.0), (0.70, 0.66), (0.96, 0.58), (1.0, 0.54)],
        rw=0.0,
        rb=0.16,
        rf=0.55,
        ws=0.70,
        length=(3.8, 4.4),
        height=(1.40, 1.50),
    ),
    "suv": dict(
        top=[(0.0, 0.80), (0.03, 0.93), (0.10, 1.0), (0.60, 1.0), (0.75, 0.66), (0.96, 0.60), (1.0, 0.58)],
        rw=0.0,
        rb=0.08,
        rf=0.62,
        ws=0.75,
        length=(4.4, 4.95),
        height=(1.62, 1.78),
    ),
}

# Ring segment ids (per side), and the number of loop intervals in each.
_SEG_FLOOR, _SEG_ROCKER, _SEG_LOWER, _SEG_GREEN, _SEG_ROOF = range(5)
_SEG_COUNTS = (3, 2, 7, 5, 6)
_REGION_BODY, _REGION_FRONT, _REGION_REAR, _REGION_WHEEL, _REGION_INTERIOR = range(5)


@dataclass
class SynthCar:
    """A generated model: the ApolloCar3D mesh, its part annotation and per-face materials (F,) int8."""

    model: CarModel
    parts: PartAnnotation
    materials: np.ndarray


def _smooth_profile(points, s: np.ndarray, width: float = 0.03) -> np.ndarray:
    xs, ys = zip(*points, strict=True)
    fine = np.linspace(0, 1, 801)
    f = np.interp(fine, xs, ys)
    k = max(1, int(width * 800))
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    f = np.convolve(np.pad(f, k, mode="edge"), kernel, mode="valid")
    return np.interp(s, fine, f)


@dataclass
class _Dims:
    kind: str
    length: float
    width: float  # half width
    height: float
    clearance: float
    wheel_r: float
    wheelbase: float
    wheel_z: tuple[float, float]  # rear, front wheel centre z (model z before centring)
    belt: float
    sill: float
    tumble: float


def _sample_dims(kind: str, rng: np.random.Generator) -> _Dims:
    prof = _PROFILES[kind]
    L = rng.uniform(*prof["length"])
    W = rng.uniform(0.86, 0.95) if kind != "suv" else rng.uniform(0.92, 1.0)
    H = rng.uniform(*prof["height"])
    r = rng.uniform(0.30, 0.33) if kind != "suv" else rng.uniform(0.34, 0.38)
    front_overhang = rng.uniform(0.19, 0.22) * L
    rear_overhang = rng.uniform(0.19, 0.24) * L if kind == "sedan" else rng.uniform(0.14, 0.18) * L
    zf = L / 2 - front_overhang
    zr = -L / 2 + rear_overhang
    return _Dims(
        kind=kind,
        length=L,
        width=W,
        height=H,
        clearance=0.16 if kind != "suv" else 0.22,
        wheel_r=r,
        wheelbase=zf - zr,
        wheel_z=(zr, zf),
        belt=rng.uniform(0.58, 0.63) * H + (0.04 if kind == "suv" else 0),
        sill=r + 0.05,
        tumble=rng.uniform(0.16, 0.24),
    )


def _ring_z(d: _Dims, cuts: list[float], n: int, end_front: float, end_rear: float) -> np.ndarray:
    """Ring positions along z of the straight body: uniform, with the part cut positions inserted."""
    z0, z1 = -d.length / 2 + end_rear, d.length / 2 - end_front
    zs = list(np.linspace(z0, z1, n))
    for c in cuts:
        zs = [z for z in zs if abs(z - c) > 0.35 * (z1 - z0) / n]
        zs.append(c)
    return np.array(sorted(zs))


def _section(d: _Dims, z: float, s: float, h_top: float, h_bot: float, half_w: float) -> tuple[np.ndarray, np.ndarray]:
    """Right half of a ring from floor centre to roof centre: (m + 1, 2) (x, h) and (m,) segment ids."""
    belt = min(d.belt, h_top - 0.04)
    sill = max(d.sill, h_bot + 0.05) if h_bot > d.clearance + 0.02 else d.sill
    sill = min(sill, belt - 0.05)
    w = half_w
    green_h = max(h_top - belt, 0.0)
    w_belt = w - 0.02
    w_rail = w_belt - d.tumble * green_h - 0.02
    rr = min(0.10, 0.5 * green_h + 0.03)
    pts, segs = [], []
    # floor
    wb = w - 0.10
    for t in np.linspace(0, 1, _SEG_COUNTS[0], endpoint=False):
        pts.append((wb * t, h_bot))
        segs.append(_SEG_FLOOR)
    # rocker: quarter ellipse from (wb, h_bot) to (w, sill)
    for t in np.linspace(0, 1, _SEG_COUNTS[1], endpoint=False):
        a = t * np.pi / 2
        pts.append((wb + (w - wb) * np.sin(a), h_bot + (sill - h_bot) * (1 - np.cos(a))))
        segs.append(_SEG_ROCKER)
    # lower side with a slight shoulder bulge
    for t in np.linspace(0, 1, _SEG_COUNTS[2], endpoint=False):
        x = w + (w_belt - w) * t + 0.025 * np.sin(np.pi * t)
        pts.append((x, sill + (belt - sill) * t))
        segs.append(_SEG_LOWER)
    # greenhouse
    for t in np.linspace(0, 1, _SEG_COUNTS[3], endpoint=False):
        pts.append((w_belt + (w_rail - w_belt) * t, belt + (h_top - rr - belt) * t))
        segs.append(_SEG_GREEN)
    # roof: quarter superellipse from (w_rail, h_top - rr) to (0, h_top)
    for t in np.linspace(0, 1, _SEG_COUNTS[4], endpoint=False):
        a = t * np.pi / 2
        c, sn = np.cos(a), np.sin(a)
        x = w_rail * np.sign(c) * abs(c) ** 0.35
        h = h_top - rr + rr * np.sign(sn) * abs(sn) ** 0.5 if t > 0 else h_top - rr
        pts.append((x, h))
        segs.append(_SEG_ROOF)
    pts.append((0.0, h_top))
    return np.array(pts), np.array(segs)


def _full_ring(half: np.ndarray, segs: np.ndarray, z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop (2m, 3) in (x, h, z) from a half section: right side up, then left side down.
    Returns points, the segment id of the interval starting at each point, and its side (+1 right, -1 left)."""
    m = len(half) - 1
    right = half[: m + 1]
    left = half[1:m][::-1] * np.array([-1.0, 1.0])
    xy = np.concatenate([right, left], axis=0)
    # the left half runs roof -> floor: left interval j mirrors right interval m - 1 - j
    seg_loop = np.empty(2 * m, dtype=np.int64)
    seg_loop[:m] = segs
    seg_loop[m:] = segs[::-1]
    side = np.where(np.arange(2 * m) < m, 1, -1)
    pts = np.column_stack([xy[:, 0], xy[:, 1], np.full(len(xy), z)])
    return pts, seg_loop, side


class _MeshBuilder:
    def __init__(self):
        self.verts: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.face_attr: list[np.ndarray] = []  # (region, segment, side, material)
        self.n = 0

    def add(self, verts: np.ndarray, faces: np.ndarray, attr: np.ndarray) -> None:
        self.verts.append(verts)
        self.faces.append(faces + self.n)
        self.face_attr.append(np.broadcast_to(attr, (len(faces), 4)).astype(np.int64))
        self.n += len(verts)

    def build(self):
        return np.concatenate(self.verts), np.concatenate(self.faces), np.concatenate(self.face_attr)


def _orient_outward(verts: np.ndarray, faces: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Flip faces whose normal points towards ``centre`` (for convex pieces)."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    n = np.cross(b - a, c - a)
    flip = np.sum(n * ((a + b + c) / 3 - centre), axis=1) < 0
    faces = faces.copy()
    faces[flip] = faces[flip][:, ::-1]
    return faces


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])
    return v, _orient_outward(v, f, (lo + hi) / 2)


def _wheel(centre_xhz, r: float, width: float, n: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tyre (tread + sidewalls) and rim disc on the outer side; (x, h, z) coordinates."""
    cx, ch, cz = centre_xhz
    out = np.sign(cx)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([np.zeros(n), ch + r * np.cos(a), cz + r * np.sin(a)])
    x_in, x_out = cx - out * width / 2, cx + out * width / 2
    rim_r = 0.62 * r
    rim = np.column_stack([np.zeros(n), ch + rim_r * np.cos(a), cz + rim_r * np.sin(a)])
    v = np.concatenate(
        [
            ring + [x_in, 0, 0],
            ring + [x_out, 0, 0],
            rim + [x_out + out * 0.005, 0, 0],
            [[x_in, ch, cz], [x_out + out * 0.012, ch, cz]],
        ]
    )
    i = np.arange(n)
    j = (i + 1) % n
    tread = np.concatenate([np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i])])
    side_out = np.concatenate(
        [np.column_stack([n + i, n + j, 2 * n + j]), np.column_stack([n + i, 2 * n + j, 2 * n + i])]
    )
    side_in = np.column_stack([np.full(n, 3 * n), i, j])
    hub = np.column_stack([np.full(n, 3 * n + 1), 2 * n + i, 2 * n + j])
    centre = np.array([cx, ch, cz])
    f_tyre = _orient_outward(v, np.concatenate([tread, side_out, side_in]), centre)
    f_rim = _orient_outward(v, hub, centre - [out * 0.2, 0, 0])
    faces = np.concatenate([f_tyre, f_rim])
    mats = np.concatenate([np.full(len(f_tyre), MAT["tyre"]), np.full(len(f_rim), MAT["rim"])])
    return v, faces, mats


def _body(d: _Dims, rng: np.random.Generator):
    prof = _PROFILES[d.kind]
    L = d.length
    end_front, end_rear = 0.22, 0.10
    z_ws = -L / 2 + prof["ws"] * L
    z_rw = -L / 2 + prof["rw"] * L
    arch_r = d.wheel_r + 0.06
    z_door_a = d.wheel_z[1] - arch_r - 0.04
    z_door_c = d.wheel_z[0] + arch_r + (0.02 if d.kind != "sedan" else 0.10)
    z_door_b = z_door_a - 0.52 * (z_door_a - z_door_c)
    cuts = [z_ws, z_door_a, z_door_b, z_door_c] + ([z_rw] if d.kind == "sedan" else [])
    zs = _ring_z(d, cuts, 38, end_front, end_rear)

    def top_at(z):
        return d.height * _smooth_profile(prof["top"], np.atleast_1d((z + L / 2) / L))[0]

    def bot_at(z):
        h = d.clearance
        for wz in d.wheel_z:
            dz = z - wz
            if abs(dz) < arch_r:
                h = max(h, d.wheel_r + np.sqrt(arch_r**2 - dz**2) * 0.92)
        # bumpers rise towards the ends
        tf = (z - (L / 2 - end_front - 0.35)) / 0.35
        tr = ((-L / 2 + end_rear + 0.3) - z) / 0.3
        if tf > 0:
            h = max(h, d.clearance + 0.14 * tf)
        if tr > 0:
            h = max(h, d.clearance + 0.16 * tr)
        return h

    def width_at(z):
        # plan-view rounding towards the ends
        u = (z + L / 2) / L
        return d.width * (1 - 0.05 * max(0, (u - 0.8) / 0.2) ** 2 - 0.03 * max(0, (0.15 - u) / 0.15) ** 2)

    rings, ring_seg, ring_side = [], None, None
    for z in zs:
        half, segs = _section(d, z, (z + L / 2) / L, top_at(z), bot_at(z), width_at(z))
        pts, ring_seg, ring_side = _full_ring(half, segs, z)
        rings.append(pts)
    m2 = len(ring_seg)
    # end caps: rings shrinking to a point, a rounded nose and a flatter tail
    caps = {}
    # linear scale steps keep the cap's faces close to trapezoids (no long slivers into the tip)
    cap_scales = {
        "front": (0.93, 0.82, 0.68, 0.54, 0.40, 0.26, 0.12),
        "rear": (0.95, 0.85, 0.72, 0.58, 0.44, 0.30, 0.16),
    }
    for end, depth in (("front", end_front), ("rear", end_rear)):
        base = rings[-1] if end == "front" else rings[0]
        sign = 1.0 if end == "front" else -1.0
        centre = np.array(
            [0.0, 0.5 * (base[:, 1].min() + base[:, 1].max()) + (0.05 if end == "front" else 0.0), base[0, 2]]
        )
        cap_rings = []
        for scale in cap_scales[end]:
            r = centre + (base - centre) * np.array([scale, scale, 0.0])
            # the nose slopes: the top of the front recedes more than its bottom
            lean = (r[:, 1] - centre[1]) / max(d.height, 1e-6)
            bulge = np.sqrt(max(1.0 - scale ** (4 if end == "rear" else 2), 0.0))
            r[:, 2] = base[0, 2] + sign * depth * bulge * (1 - (0.35 * lean if end == "front" else 0.0))
            cap_rings.append(r)
        tip = centre + [0, 0, sign * depth * (0.98 if end == "front" else 1.0)]
        caps[end] = (cap_rings, tip)

    all_rings = caps["rear"][0][::-1] + rings + caps["front"][0]
    region_of_ring = (
        [_REGION_REAR] * len(caps["rear"][0]) + [_REGION_BODY] * len(rings) + [_REGION_FRONT] * len(caps["front"][0])
    )
    V = np.concatenate(all_rings + [caps["rear"][1][None], caps["front"][1][None]])
    nr = len(all_rings)
    tip_rear, tip_front = nr * m2, nr * m2 + 1
    faces, attr = [], []
    i = np.arange(m2)
    j = (i + 1) % m2
    for k in range(nr - 1):
        a, b = k * m2, (k + 1) * m2
        # a face between ring k and k+1 belongs to the region of the ring nearer the middle
        reg = region_of_ring[k] if region_of_ring[k] == _REGION_FRONT else region_of_ring[k + 1]
        if region_of_ring[k] == _REGION_REAR:
            reg = _REGION_REAR
        quads1 = np.column_stack([a + i, b + i, b + j])
        quads2 = np.column_stack([a + i, b + j, a + j])
        faces += [quads1, quads2]
        at = np.column_stack([np.full(m2, reg), ring_seg, ring_side, np.zeros(m2, int)])
        attr += [at, at]
    faces.append(np.column_stack([np.full(m2, tip_rear), i, j]))
    attr.append(np.column_stack([np.full(m2, _REGION_REAR), ring_seg, ring_side, np.zeros(m2, int)]))
    last = (nr - 1) * m2
    faces.append(np.column_stack([np.full(m2, tip_front), last + j, last + i]))
    attr.append(np.column_stack([np.full(m2, _REGION_FRONT), ring_seg, ring_side, np.zeros(m2, int)]))
    F = np.concatenate(faces)
    A = np.concatenate(attr)
    # orient outward by signed volume
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    vol = np.sum(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6
    if vol < 0:
        F = F[:, ::-1].copy()
    marks = dict(
        z_ws=z_ws,
        z_rw=z_rw,
        z_a=z_door_a,
        z_b=z_door_b,
        z_c=z_door_c,
        z_front=zs[-1],
        z_rear=zs[0],
        top_at=top_at,
        width_at=width_at,
    )
    return V, F, A, marks


def _assign(d: _Dims, V, F, A, marks) -> tuple[np.ndarray, np.ndarray]:
    """Per-face part label (index into PART_NAMES, -1 body) and material of the body faces."""
    cen = V[F].mean(axis=1)
    x, h, z = cen[:, 0], cen[:, 1], cen[:, 2]
    region, seg, side = A[:, 0], A[:, 1], A[:, 2]
    W, H = d.width, d.height
    label = np.full(len(F), -1, dtype=np.int64)
    mat = np.full(len(F), MAT["paint"], dtype=np.int64)
    P = {n: i for i, n in enumerate(PART_NAMES)}
    body = region == _REGION_BODY
    front = region == _REGION_FRONT
    rear = region == _REGION_REAR
    upper = np.isin(seg, (_SEG_GREEN, _SEG_ROOF))
    sides = np.isin(seg, (_SEG_LOWER, _SEG_GREEN))
    top_h = np.array([marks["top_at"](zz) for zz in z])

    # lights first (semantic parts), so movable parts never take their faces
    hl_lo, hl_hi = 0.50 * H - 0.03, 0.50 * H + 0.09
    near_front = front | (body & (z > marks["z_front"] - 0.12) & (seg == _SEG_LOWER))
    head = near_front & (h > hl_lo) & (h < hl_hi) & (np.abs(x) > 0.48 * W)
    tl_lo, tl_hi = (0.56 * H, 0.66 * H) if d.kind != "suv" else (0.50 * H, 0.64 * H)
    near_rear = rear | (body & (z < marks["z_rear"] + 0.10) & sides)
    tail = near_rear & (h > tl_lo) & (h < tl_hi) & (np.abs(x) > 0.52 * W)
    # car's left is -x
    label[head & (x < 0)] = P["headlight_left"]
    label[head & (x > 0)] = P["headlight_right"]
    label[tail & (x < 0)] = P["taillight_left"]
    label[tail & (x > 0)] = P["taillight_right"]
    mat[head] = MAT["headlight"]
    mat[tail] = MAT["taillight"]

    free = label < 0
    bonnet = free & body & upper & (z > marks["z_ws"] + 0.005)
    label[bonnet] = P["bonnet"]
    if d.kind == "sedan":
        trunk = free & body & upper & (z < marks["z_rw"] - 0.005)
    else:
        trunk = free & rear & (h > tl_lo - 0.02) & (np.abs(x) < 0.80 * W)
        trunk |= free & body & (seg == _SEG_ROOF) & (z < marks["z_rear"] + 0.02)
    label[trunk] = P["trunk"]
    for name, z_lo, z_hi in (("door_f", marks["z_b"], marks["z_a"]), ("door_b", marks["z_c"], marks["z_b"])):
        door = free & body & sides & (z > z_lo + 0.003) & (z < z_hi - 0.003)
        label[door & (side < 0)] = P[name + "l"]
        label[door & (side > 0)] = P[name + "r"]

    # glass: side windows inside the pillars, windshield, rear window
    green_h = top_h - np.minimum(d.belt, top_h - 0.04)
    cabin = green_h > 0.25 * H
    zc = z[cabin & body]
    g0, g1 = (zc.min(), zc.max()) if zc.size else (0.0, 0.0)
    side_glass = (
        body
        & (seg == _SEG_GREEN)
        & cabin
        & (z > g0 + 0.10)
        & (z < g1 - 0.06)
        & (np.abs(z - marks["z_b"]) > 0.06)
        & (h > d.belt + 0.03)
    )
    mat[side_glass] = MAT["glass"]
    roof_slope = body & (seg == _SEG_ROOF) & (green_h > 0.05) & (green_h < 0.92 * (H - d.belt)) & (np.abs(x) < 0.72 * W)
    mat[roof_slope] = MAT["glass"]
    if d.kind != "sedan":
        rear_glass = rear & (h > d.belt + 0.05) & (np.abs(x) < 0.62 * W) & (h < top_h - 0.06)
        mat[rear_glass] = MAT["glass"]
    # bumpers and grille
    bumper = (
        (front | rear | (body & ((z > marks["z_front"] - 0.25) | (z < marks["z_rear"] + 0.2))))
        & (h < 0.36 * H)
        & (label < 0)
    )
    mat[bumper] = MAT["plastic"]
    grille = front & (h > 0.33 * H) & (h < hl_lo + 0.02) & (np.abs(x) < 0.40 * W)
    mat[grille] = MAT["plastic"]
    mat[np.isin(seg, (_SEG_FLOOR,)) & ~(front | rear)] = MAT["plastic"]
    return label, mat


def _split_parts(V, F, labels, movable_ids, gap: float):
    """Give each movable part its own vertices and inset its rim by ``gap`` (the cut line).

    Parts own disjoint faces, so each part's faces still index the original vertices when it is split."""
    F = F.copy()
    chunks = [V]
    total = len(V)
    for pid in movable_ids:
        fm = labels == pid
        if not fm.any():
            continue
        used = np.unique(F[fm])
        boundary = np.isin(used, np.unique(F[~fm]))
        dup = V[used].copy()
        # inset the rim towards the part's centroid: a gap of ``gap`` metres along the surface
        dirs = dup.mean(axis=0) - dup[boundary]
        dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-9)
        dup[boundary] += gap * dirs
        lut = np.full(len(V), -1, dtype=np.int64)
        lut[used] = total + np.arange(len(used))
        F[fm] = lut[F[fm]]
        chunks.append(dup)
        total += len(used)
    return np.concatenate(chunks), F


def _unweld_materials(V, F, mats):
    """Duplicate vertices shared by faces of different materials (crisp edges, like real CAD exports)."""
    out_v = [V]
    F = F.copy()
    total = len(V)
    for m in np.unique(mats)[1:]:
        fm = mats == m
        used = np.unique(F[fm])
        shared = np.intersect1d(used, np.unique(F[~fm]))
        if shared.size == 0:
            continue
        lut = np.arange(total)
        lut[shared] = total + np.arange(len(shared))
        out_v.append(np.concatenate(out_v)[shared])
        total += len(shared)
        F[fm] = lut[F[fm]]
    return np.concatenate(out_v), F


def _signed_hinge(direction, origin, verts_part, outward) -> np.ndarray:
    """Sign the hinge direction so a positive rotation moves the part along ``outward``."""
    d = np.asarray(direction, float)
    c = verts_part.mean(axis=0)
    moved = (c - origin) @ axis_angle_rotation(d, np.deg2rad(10)).T + origin
    return d if np.dot(moved - c, outward) > 0 else -d


def make_car(kind: str, rng: np.random.Generator, name: str) -> SynthCar:
    """Generate one car of ``kind`` (``sedan``, ``hatchback`` or ``suv``) in the ApolloCar3D model frame.

    Returns a :class:`SynthCar`: vertices (V, 3) float64 metres, faces (F, 3) int64 0-based, the
    ``vusnet-parts/1`` annotation (6 movable parts with hinges + 4 lights) and per-face materials.
    """
    if kind not in BODY_KINDS:
        raise ValueError(f"car kind must be one of {BODY_KINDS}, got {kind!r}")
    d = _sample_dims(kind, rng)
    Vb, Fb, Ab, marks = _body(d, rng)
    labels, mats = _assign(d, Vb, Fb, Ab, marks)
    movable = [PART_NAMES.index(n) for n in ("bonnet", "trunk", "door_fl", "door_fr", "door_bl", "door_br")]
    Vb, Fb = _split_parts(Vb, Fb, labels, movable, GAP)

    mb = _MeshBuilder()
    mb.add(Vb, Fb, np.zeros(4, int))
    face_labels = [labels]
    face_mats = [mats]
    for wz in d.wheel_z:
        for sx in (-1, 1):
            wv, wf, wm = _wheel((sx * (d.width - 0.13), d.wheel_r, wz), d.wheel_r, 0.22)
            mb.add(wv, wf, np.array([_REGION_WHEEL, 0, sx, 0]))
            face_labels.append(np.full(len(wf), -1))
            face_mats.append(wm)
    # interior: dashboard, front seats, rear bench
    seat_w = d.width - 0.25
    z_a, z_b, z_c = marks["z_a"], marks["z_b"], marks["z_c"]
    boxes = [
        ((-seat_w, d.belt - 0.15, z_a - 0.05), (seat_w, d.belt + 0.02, z_a + 0.35)),
        ((-seat_w + 0.05, 0.35, z_b + 0.05), (-0.1, d.belt + 0.25, z_b + 0.25)),
        ((0.1, 0.35, z_b + 0.05), (seat_w - 0.05, d.belt + 0.25, z_b + 0.25)),
        ((-seat_w + 0.05, 0.35, z_c), (seat_w - 0.05, d.belt + 0.2, z_c + 0.2)),
    ]
    for lo, hi in boxes:
        bv, bf = _box(lo, hi)
        mb.add(bv, bf, np.array([_REGION_INTERIOR, 0, 0, 0]))
        face_labels.append(np.full(len(bf), -1))
        face_mats.append(np.full(len(bf), MAT["interior"]))
    V, F, _ = mb.build()
    labels = np.concatenate(face_labels)
    mats = np.concatenate(face_mats)
    V, F = _unweld_materials(V, F, mats)
    # drop vertices no face uses (cap duplicates), keep order deterministic
    used = np.unique(F)
    lut = np.full(len(V), -1, dtype=np.int64)
    lut[used] = np.arange(len(used))
    V, F = V[used], lut[F]
    # (x, h, z) -> model frame: y = -h, centred bounding box
    Vm = np.column_stack([V[:, 0], -V[:, 1], V[:, 2]])
    F = F[:, ::-1].copy()  # y = -h mirrors the mesh: keep the faces' normals pointing outwards
    shift = 0.5 * (Vm.min(0) + Vm.max(0))
    Vm -= shift

    parts = {}
    for pid, pname in enumerate(PART_NAMES):
        fidx = np.nonzero(labels == pid)[0]
        if fidx.size == 0:
            continue
        if pid >= 6:
            parts[pname] = Part(pname, "semantic", fidx.astype(np.int64))
            continue
        pv = Vm[np.unique(F[fidx])]
        if pname == "bonnet":
            origin = np.array([0.0, -marks["top_at"](marks["z_ws"]), marks["z_ws"]]) - shift
            axis, outward, rng_deg = [1.0, 0, 0], MODEL_FRAME["up"], (0.0, 60.0)
        elif pname == "trunk":
            if kind == "sedan":
                zt = marks["z_rw"]
                origin = np.array([0.0, -marks["top_at"](zt), zt]) - shift
                rng_deg = (0.0, 70.0)
            else:
                origin = np.array([0.0, pv[:, 1].min() + 0.01, pv[:, 2].max()])
                rng_deg = (0.0, 80.0)
            axis, outward = [1.0, 0, 0], MODEL_FRAME["up"]
        else:
            zf = marks["z_a"] if pname in ("door_fl", "door_fr") else marks["z_b"]
            x_side = pv[:, 0].min() if pname.endswith("l") else pv[:, 0].max()
            origin = np.array([x_side, float(np.mean(pv[:, 1])), zf - shift[2]])
            axis = [0.0, 1.0, 0.0]
            outward = -MODEL_FRAME["left"] if pname.endswith("r") else MODEL_FRAME["left"]
            rng_deg = (0.0, 70.0)
        direction = _signed_hinge(axis, origin, pv, outward)
        parts[pname] = Part(pname, "movable", fidx.astype(np.int64), Hinge(origin, direction), rng_deg)
    model = CarModel(name=name, vertices=Vm, faces=F.astype(np.int64), car_type=CAR_TYPE[kind])
    ann = PartAnnotation(model=name, frame={k: v.copy() for k, v in MODEL_FRAME.items()}, parts=parts)
    return SynthCar(model=model, parts=ann, materials=mats.astype(np.int8))


def real_model_materials(model: CarModel, parts: PartAnnotation | None) -> np.ndarray:
    """Per-face materials for a real ApolloCar3D model (which has none): lights from the part annotation,
    tyres at the bottom near the wheels, glass on steep faces of the upper third, the rest paint."""
    V, F = model.vertices, model.faces
    cen = V[F].mean(axis=1)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    h = V[:, 1].max() - cen[:, 1]  # height above the wheel bottoms (y is down)
    H = V[:, 1].max() - V[:, 1].min()
    mats = np.full(len(F), MAT["paint"], dtype=np.int8)
    mats[(h > 0.62 * H) & (h < 0.93 * H) & (np.abs(n[:, 1]) < 0.85)] = MAT["glass"]
    mats[(h < 0.22 * H) & (np.abs(cen[:, 0]) > 0.6 * np.abs(V[:, 0]).max())] = MAT["tyre"]
    if parts is not None:
        for name in ("headlight_left", "headlight_right"):
            if name in parts.parts:
                mats[parts.parts[name].faces] = MAT["headlight"]
        for name in ("taillight_left", "taillight_right"):
            if name in parts.parts:
                mats[parts.parts[name].faces] = MAT["taillight"]
    return mats
