"""Coarse-to-fine placement of a posed body next to an opened car part (the paper's VHI "coarse to fine").

Coarse: the body is put in the car's model frame relative to the opened part (beside the open door,
behind the trunk, in front of the bonnet), facing the part, feet on the ground plane. Fine: the arm chain
is adjusted by analytic two-bone IK so the palm reaches a target on the part (the door's free edge, the
lid's edge, the engine bay under the bonnet). Candidates whose body (or luggage) intersects the car are
rejected and another candidate is drawn.

Frames: everything here is in the car's **model frame** (as stored in the model file, metres); the car's
own ``front``/``left``/``up`` come from its part annotation. The ground plane is ``v . up = ground`` with
``ground`` the lowest car vertex along ``up`` (the tyres' contact).

Collision test (:class:`CarCollider`): the closed car is voxelised (surface samples -> voxels -> the
solid of :func:`solid_from_surface`, robust to the open meshes of ApolloCar3D), and the depth inside the
solid is its Euclidean distance transform; a point
penetrates when it lies deeper than ``tolerance``. Just behind an opened bonnet or trunk lid (within
``opening_depth`` of the part's closed surface) the solid counts as free space: hands and luggage reach
into the engine bay or the boot. The opened part itself is tested as surface samples (a thin panel):
a point closer than ``tolerance`` to it penetrates, except the grasping hand.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from augment.camera import rotate_about_hinge
from augment.human.body import BodyModel, PosedBody, rotation_between, rotvec_to_matrix
from augment.human.motion import MOTION_PARTS, MOTIONS, MotionSample, frame_rotations
from augment.parts import PartAnnotation


def sample_surface(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on the triangles, no two neighbours farther apart than ~``spacing``; returns (points, face)."""
    tri = vertices[faces]
    edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    n = np.maximum(1, np.ceil(edge / spacing).astype(np.int64))
    pts, owner = [], []
    for k in np.unique(n):
        sel = np.nonzero(n == k)[0]
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = i + j <= k
        a, b = i[keep] / k, j[keep] / k
        w = np.stack([1 - a - b, a, b], axis=1)  # (S, 3)
        p = np.einsum("sk,fkd->fsd", w, tri[sel]).reshape(-1, 3)
        pts.append(p)
        owner.append(np.repeat(sel, len(w)))
    return np.concatenate(pts), np.concatenate(owner)


def solid_from_surface(surface: np.ndarray, min_axes: int = 2) -> np.ndarray:
    """Inside of a voxelised, possibly open surface: voxels with surface on *both* sides along at least
    ``min_axes`` of the three grid axes (or on the surface).

    ApolloCar3D meshes are not closed (open undersides, gaps at the windows), so hole filling leaks; a
    point in the cabin still has the body on both sides along two axes, while a point beside, above or
    in front of the car has it on one side at most along each.
    """
    s = ndimage.binary_closing(surface, iterations=1)
    count = np.zeros(s.shape, dtype=np.int8)
    for ax in range(3):
        fwd = np.logical_or.accumulate(s, axis=ax)
        bwd = np.flip(np.logical_or.accumulate(np.flip(s, axis=ax), axis=ax), axis=ax)
        count += (fwd & bwd).astype(np.int8)
    return (count >= min_axes) | s


class CarSolid:
    """The closed car voxelised and the depth inside its solid: the part-independent (and costly) half of a
    :class:`CarCollider`, shared by the colliders of the car's parts.

    The depth grid is kept as the integer squared distance in voxels (uint16: the Euclidean distance
    transform is the square root of an integer) and decoded through a lookup table, so it takes half the
    memory of a float32 grid and gives the same float32 depths.

    Args:
        vertices, faces: the closed car (model frame, metres; faces 0-based).
        voxel: voxel size (metres).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, voxel: float = 0.03):
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        self.voxel = voxel
        self.lo = v.min(0) - 3 * voxel
        self.shape = tuple(int(n) for n in np.ceil((v.max(0) + 3 * voxel - self.lo) / voxel).astype(np.int64) + 1)
        pts, _ = sample_surface(v, f, voxel * 0.5)
        surf = np.zeros(self.shape, dtype=bool)
        idx = np.floor((pts - self.lo) / voxel).astype(np.int64)
        surf[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        dist = ndimage.distance_transform_edt(solid_from_surface(surf))  # voxels, 0 outside
        sq = np.rint(dist * dist)
        if sq.max() > np.iinfo(np.uint16).max:
            raise ValueError(f"car solid too deep for its depth grid: {dist.max():.0f} voxels of {voxel} m")
        self.sq_depth = sq.astype(np.uint16)
        # Decoded as distance_transform_edt(...).astype(float32) * voxel would give it (0 outside).
        self._lut = np.sqrt(np.arange(int(sq.max()) + 1, dtype=np.float64)).astype(np.float32) * voxel

    def voxel_index(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(idx (N, 3) int64, inside (N,) bool)``: the voxel of each point and whether it lies in the grid."""
        idx = np.floor((np.asarray(points) - self.lo) / self.voxel).astype(np.int64)
        return idx, np.all((idx >= 0) & (idx < np.array(self.shape)), axis=1)

    def depth_at(self, idx: np.ndarray) -> np.ndarray:
        """(N,) float32 depth (metres) of in-grid voxels ``idx`` (N, 3)."""
        return self._lut[self.sq_depth[idx[:, 0], idx[:, 1], idx[:, 2]]]


class CarCollider:
    """Penetration test of points against a car with one part opened (model frame, see module docstring).

    Args:
        vertices, faces: the closed car (model frame, metres; faces 0-based).
        part_faces: (N,) faces of the opened part; ``hinge_origin``, ``hinge_direction``: its hinge.
        voxel: voxel size of the solid (metres).
        opening_depth: free depth behind an opened bonnet/trunk lid (metres); 0 for doors.
        solid: the car's :class:`CarSolid` when already built (it must be of these vertices and faces and
            of ``voxel``); only the part's samples and the free space behind it are built then.
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        part_faces: np.ndarray | None = None,
        hinge_origin=None,
        hinge_direction=None,
        voxel: float = 0.03,
        opening_depth: float = 0.0,
        solid: CarSolid | None = None,
    ):
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if solid is None:
            solid = CarSolid(v, f, voxel)
        elif solid.voxel != voxel:
            raise ValueError(f"CarCollider: solid voxel {solid.voxel} differs from voxel {voxel}")
        self.solid = solid
        self.voxel = voxel
        self.lo = solid.lo
        self.part_points = np.zeros((0, 3))
        self.hinge = None
        self._free: tuple[np.ndarray, np.ndarray] | None = None  # (offset (3,), bool crop of the grid)
        if part_faces is not None and len(part_faces):
            pf = f[np.asarray(part_faces, dtype=np.int64)]
            self.part_points, _ = sample_surface(v, pf, 0.01)
            self.hinge = (np.asarray(hinge_origin, dtype=np.float64), np.asarray(hinge_direction, dtype=np.float64))
            if opening_depth > 0:
                # Free space just behind the part: voxels within opening_depth of its closed surface, found
                # in a crop of the grid around the part's voxels (every voxel outside it is farther).
                pi, inside = solid.voxel_index(self.part_points)
                pi = pi[inside]
                if len(pi):
                    r = int(np.ceil(opening_depth / voxel)) + 1
                    off = np.maximum(pi.min(0) - r, 0)
                    end = np.minimum(pi.max(0) + r + 1, np.array(solid.shape))
                    not_part = np.ones(tuple(end - off), dtype=bool)
                    q = pi - off
                    not_part[q[:, 0], q[:, 1], q[:, 2]] = False
                    self._free = (off, ndimage.distance_transform_edt(not_part) * voxel < opening_depth)
        # Sliding-midpoint tree (no median balancing): same exact nearest distances, built and queried faster.
        self._tree = (
            cKDTree(self.part_points, balanced_tree=False, compact_nodes=False) if len(self.part_points) else None
        )
        self.angle = 0.0

    def set_angle(self, angle: float) -> None:
        """Open the part to ``angle`` radians about its hinge (queries move into the closed part's frame,
        so the search tree is built once)."""
        self.angle = float(angle)

    def solid_depth(self, points: np.ndarray) -> np.ndarray:
        """(N,) depth (metres) of each point inside the closed car's solid (0 outside and in the free space
        behind an opened lid)."""
        idx, inside = self.solid.voxel_index(points)
        out = np.zeros(len(idx), dtype=np.float32)
        i = idx[inside]
        d = self.solid.depth_at(i)
        if self._free is not None:
            off, free = self._free
            j = i - off
            near = np.flatnonzero(np.all((j >= 0) & (j < np.array(free.shape)), axis=1))
            jn = j[near]
            d[near[free[jn[:, 0], jn[:, 1], jn[:, 2]]]] = 0.0
        out[inside] = d
        return out

    def part_distance(self, points: np.ndarray, upper: float = 0.1) -> np.ndarray:
        """(N,) distance (metres) to the opened part's surface samples; inf beyond ``upper`` or without a part."""
        if self._tree is None:
            return np.full(len(points), np.inf)
        q = np.asarray(points, dtype=np.float64)
        if self.angle != 0.0:
            q = rotate_about_hinge(q, self.hinge[0], self.hinge[1], -self.angle)
        d, _ = self._tree.query(q, distance_upper_bound=upper)
        return d

    def penetrating(self, points: np.ndarray, tolerance: float, part_exempt: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: deeper than ``tolerance`` in the solid, or within ``tolerance`` of the opened part
        (``part_exempt`` (N,) bool skips the second test, e.g. for the grasping hand)."""
        bad = self.solid_depth(points) > tolerance
        near = self.part_distance(points, upper=2 * tolerance) < tolerance
        if part_exempt is not None:
            near &= ~part_exempt
        return bad | near


@dataclass
class PlacementConfig:
    """Placement parameters (metres, degrees)."""

    max_tries: int = 24
    tolerance: float = 0.02  # allowed penetration depth / clearance to the opened part
    ik_tolerance: float = 0.02  # the palm must end this close to its target
    collision_stride: int = 3  # test every n-th body vertex
    door_grip_height: tuple[float, float] = (0.85, 1.15)  # above ground
    door_lateral: tuple[float, float] = (0.30, 0.55)  # body centre outside the car's side
    rear_gap: tuple[float, float] = (0.18, 0.35)  # behind the rear bumper
    front_gap: tuple[float, float] = (0.10, 0.22)  # in front of the front bumper
    yaw_jitter_deg: float = 15.0
    bystander_gap: tuple[float, float] = (0.35, 1.6)  # a bystander's feet this far out of the car's footprint box
    bystander_clearance: float = 0.9  # ground distance of a bystander's feet from opened parts and other people


@dataclass
class Placement:
    """A body placed next to the car (car model frame).

    Attributes:
        body: the posed body, vertices etc. in the car's model frame.
        targets: hand side -> (3,) target point the palm was brought to.
        palms: hand side -> (3,) palm position reached.
        luggage_vertices / luggage_faces: the carried case (model frame) or None.
        sample: the motion sample that was placed; tries: candidates drawn.
        body_to_model: (R (3, 3), t (3,)) rigid map of the body frame into the car's model frame.
    """

    body: PosedBody
    targets: dict[str, np.ndarray]
    palms: dict[str, np.ndarray]
    sample: MotionSample
    tries: int
    body_to_model: tuple[np.ndarray, np.ndarray]
    luggage_vertices: np.ndarray | None = None
    luggage_faces: np.ndarray | None = None
    ground: float = 0.0
    extra: dict = field(default_factory=dict)


class PlacementError(RuntimeError):
    """No candidate placement passed the reach and collision tests."""


def box_mesh(size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box centred at the origin: (8, 3) vertices, (12, 3) outward-wound faces."""
    s = np.asarray(size, dtype=np.float64) / 2
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * s
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ],
        dtype=np.int64,
    )
    return v, f


def two_bone_ik(
    body: BodyModel,
    D: np.ndarray,
    heads: np.ndarray,
    side: str,
    target: np.ndarray,
    pole: np.ndarray,
    translation: np.ndarray | None = None,
) -> np.ndarray:
    """Analytic two-bone IK of the arm ``side`` so the palm reaches ``target`` (body frame).

    Bends the elbow about its hinge until the shoulder-palm distance equals the shoulder-target distance
    (clamped to the reachable range), swings the shoulder so the palm lies on the shoulder-target line,
    then turns the arm about that line so the elbow points towards ``pole``. Returns new rotations.
    """
    D = D.copy()
    js, je = body.bone(f"upperarm01.{side}"), body.bone(f"lowerarm01.{side}")
    palm_rest = body.palm_point_rest(side, heads)

    def fk():
        W, p = body.forward_kinematics(D, heads, translation)
        return W, p, body.palm(side, heads, W, p, palm_rest)

    W, p, P = fk()
    S, E = p[js], p[je]
    a, b = np.linalg.norm(E - S), np.linalg.norm(P - E)
    c = np.clip(np.linalg.norm(target - S), abs(a - b) + 1e-3, a + b - 1e-3)
    gamma = np.arccos(np.clip((a * a + b * b - c * c) / (2 * a * b), -1, 1))
    u, f = S - E, P - E
    gamma0 = np.arccos(np.clip(u @ f / (a * b), -1, 1))
    n = np.cross(u, f)
    if np.linalg.norm(n) < 1e-6:
        n = W[je] @ np.array([1.0, 0.0, 0.0])
    n /= np.linalg.norm(n)
    R_el = rotvec_to_matrix(n * (gamma - gamma0))  # about u x f: opens the angle from u
    Wpe = W[body.parents[je]]
    D[je] = Wpe.T @ R_el @ Wpe @ D[je]

    W, p, P = fk()
    S, E = p[js], p[je]
    R_sw = rotation_between(P - S, target - S)
    axis = (target - S) / max(np.linalg.norm(target - S), 1e-9)
    e = R_sw @ (E - S)
    e_perp = e - (e @ axis) * axis
    pole_perp = pole - (pole @ axis) * axis
    if np.linalg.norm(e_perp) > 1e-6 and np.linalg.norm(pole_perp) > 1e-6:
        e_perp /= np.linalg.norm(e_perp)
        pole_perp /= np.linalg.norm(pole_perp)
        phi = np.arctan2(np.cross(e_perp, pole_perp) @ axis, e_perp @ pole_perp)
        R_sw = rotvec_to_matrix(axis * phi) @ R_sw
    Wps = W[body.parents[js]]
    D[js] = Wps.T @ R_sw @ Wps @ D[js]
    return D


def _part_geometry(vertices, faces, parts: PartAnnotation, part: str, angle: float):
    if part not in parts.parts:
        raise KeyError(f"part annotation of {parts.model!r} has no part {part!r}; it has {list(parts.parts)}")
    p = parts.parts[part]
    if p.hinge is None:
        raise ValueError(f"part annotation of {parts.model!r}: part {part!r} has no hinge")
    vid = np.unique(faces[p.faces])
    closed = vertices[vid]
    opened = rotate_about_hinge(closed, p.hinge.origin, p.hinge.direction, angle)
    return p, closed, opened


def car_axes(frame: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The car's ``front``, ``left``, ``up`` (model frame, unit, right-handed: front = left x up) from its part
    annotation's ``frame`` (left made orthogonal to up)."""
    F, L, U = (np.asarray(frame[k], dtype=np.float64) for k in ("front", "left", "up"))
    L = L - (L @ U) * U
    L /= np.linalg.norm(L)
    return np.cross(L, U), L, U


def feet_on_ground(body: BodyModel, rest_v: np.ndarray, heads: np.ndarray, D: np.ndarray) -> np.ndarray:
    """(3,) body-frame translation that puts the posed shoes' lowest point on the body's ground (y = 0)."""
    W, pj = body.forward_kinematics(D, heads)
    shoes = body.skin(rest_v, heads, W, pj, body.region_vertices("shoes"))
    return np.array([0.0, -shoes[:, 1].min(), 0.0])


def place_body(
    body: BodyModel,
    sample_fn,
    vertices: np.ndarray,
    faces: np.ndarray,
    parts: PartAnnotation,
    part: str,
    angle: float,
    rng: np.random.Generator,
    collider: CarCollider | None = None,
    config: PlacementConfig | None = None,
) -> Placement:
    """Place a body interacting with ``part`` opened by ``angle`` radians (all in the car's model frame).

    Args:
        body: the body model.
        sample_fn: ``sample_fn(rng) -> MotionSample`` drawing a motion frame (a new one per try).
        vertices, faces: the car in its closed state (model frame).
        parts: the car's part annotation (frame + hinges). ``part``: the opened part.
        collider: a :class:`CarCollider` for this car and part (built here when None).
    Raises:
        PlacementError: after ``config.max_tries`` candidates failed.
    """
    cfg = config or PlacementConfig()
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    F, L, U = car_axes(parts.frame)
    ground = float((vertices @ U).min())
    p, closed, opened = _part_geometry(vertices, faces, parts, part, angle)
    if collider is None:
        collider = CarCollider(
            vertices,
            faces,
            p.faces,
            p.hinge.origin,
            p.hinge.direction,
            opening_depth=0.0 if part.startswith("door") else 0.35,
        )
    collider.set_angle(angle)
    proj_f, proj_l = vertices @ F, vertices @ L
    stride_ids = np.arange(0, len(body.rest_vertices), cfg.collision_stride)
    last_reason = "no candidate drawn"
    rejected: Counter = Counter()
    for attempt in range(1, cfg.max_tries + 1):
        s = sample_fn(rng)
        frame = s.frame
        # ---- coarse: the part target, a heading facing the part, and the body beside the target.
        sgn = 1.0 if s.primary == "L" else -1.0  # the target lies on the primary hand's side
        side_off = rng.uniform(0.12, 0.30) * sgn
        reach = rng.uniform(0.12, 0.32)
        base = None
        if part.startswith("door"):
            side_sign = 1.0 if part.endswith("l") else -1.0  # door_fl / door_bl are on the car's left
            out = side_sign * L
            axis_o, axis_d = p.hinge.origin, p.hinge.direction / np.linalg.norm(p.hinge.direction)
            rel = opened - axis_o
            radial = np.linalg.norm(rel - np.outer(rel @ axis_d, axis_d), axis=1)
            height = opened @ U - ground
            grip = rng.uniform(*cfg.door_grip_height)
            band = np.abs(height - grip) < 0.12
            if not band.any():
                band = np.abs(height - grip) <= np.abs(height - grip).min() + 1e-9
            # The body stands beside the car just past the free edge (outside the door's sweep, so any
            # opening angle leaves room), ``door_lateral`` out from the closed door's outer surface.
            away = -F * np.sign((axis_o - closed.mean(0)) @ F)  # along the car, from the hinge to the edge
            along = (away @ F) * (float((opened @ away).max()) + rng.uniform(0.2, 0.45))
            lateral = float((closed @ out).max()) + rng.uniform(*cfg.door_lateral)
            base = F * along + out * lateral
            # The hand target: on the door's free edge (within 10 cm of its farthest point from the hinge)
            # at grip height, the point nearest to the body's shoulders.
            edge = band & (radial > radial[band].max() - 0.10)
            chest = base + (ground + 1.35) * U
            target = opened[edge][np.argmin(np.linalg.norm(opened[edge] - chest, axis=1))]
            # get_in: turned from the door towards the cabin; get_out: stepping out, turned from the car.
            theta = np.deg2rad(rng.uniform(20.0, 60.0) if s.motion == "get_in" else rng.uniform(0.0, 40.0))
            if s.motion == "get_in":
                facing = -away * np.cos(theta) - out * np.sin(theta)
            else:
                facing = out * np.cos(theta) - away * np.sin(theta)
        elif part == "trunk":
            lat = rng.uniform(-0.3, 0.3)
            hinge_d = np.linalg.norm(np.cross(opened - p.hinge.origin, p.hinge.direction), axis=1)
            edge = hinge_d > hinge_d.max() - 0.08
            lid_edge = opened[edge][np.argmin(np.abs(opened[edge] @ L - lat))]
            # The raised lid's edge when a standing person reaches it, else the boot's rear lip (the
            # closed lid's rear edge), where a hand rests while a case goes over it.
            rear = (closed @ F) < (closed @ F).min() + 0.12
            lip = closed[rear][np.argmin(np.abs(closed[rear] @ L - lat))]
            reachable = (lid_edge @ U - ground) < 1.55 and (lid_edge @ F - proj_f.min()) < 0.45
            target = lid_edge if reachable else lip
            facing = F.copy()
        elif part == "bonnet":
            fwd = closed @ F
            lat = rng.uniform(-0.25, 0.25)
            sel = (fwd > fwd.max() - rng.uniform(0.3, 0.5)) & (fwd < fwd.max() - 0.1)
            target = closed[sel][np.argmin(np.abs(closed[sel] @ L - lat))] - 0.06 * U
            facing = -F
            reach = rng.uniform(0.35, 0.55)
        else:
            raise ValueError(f"no interaction placement for part {part!r}")
        yaw_extra = 0.0
        yaw = np.deg2rad(rng.normal(0.0, cfg.yaw_jitter_deg) + yaw_extra)
        facing = rotvec_to_matrix(U * yaw) @ facing
        facing = facing - (facing @ U) * U
        facing /= np.linalg.norm(facing)
        left_b = np.cross(U, facing)
        R_bm = np.column_stack([left_b, U, facing])  # body (x left, y up, z forward) -> model
        if base is not None:
            # Doors: the primary hand is the one on the edge's side of the body.
            side = "L" if (target - base) @ left_b > 0 else "R"
            if side != s.primary:
                s = replace(s, primary=side)
        else:
            # Body origin on the ground: the target sits ``reach`` ahead and ``side_off`` to the primary side.
            tg = target - (target @ U) * U
            base = tg - R_bm @ np.array([side_off, 0.0, reach]) + frame.step * facing
        if part == "trunk":  # keep clear of the bumper: at least the rear gap behind the car
            base = base + max(0.0, (base @ F) - (proj_f.min() - rng.uniform(*cfg.rear_gap))) * -F
        elif part == "bonnet":
            base = base + max(0.0, (proj_f.max() + rng.uniform(*cfg.front_gap)) - (base @ F)) * F
        # Primary hand: the one on the target's side, unless the target is straight ahead (then handedness).
        rest_v, heads = body.shaped(s.betas)
        D = frame_rotations(body, frame, s.primary, heads)
        # ---- feet on the ground: posed shoes' lowest point -> ground.
        trans = feet_on_ground(body, rest_v, heads, D)
        origin = base + ground * U  # base lies in the plane through the model origin; drop it to the ground
        origin = origin - (origin @ U) * U + ground * U
        sec = "R" if s.primary == "L" else "L"
        case_centre = None
        if s.luggage_size is not None:
            W0, p0 = body.forward_kinematics(D, heads, trans)
            size = s.luggage_size
            if frame.secondary_flex > 50.0:
                # Arm raised: the case rests on the boot lip, mostly inside the opening, beside the primary
                # hand; the secondary hand holds its top handle (an IK target of its own).
                fwd, out_sec = R_bm[:, 2], R_bm[:, 0] * (1.0 if sec == "L" else -1.0)
                case_centre = lip + out_sec * 0.22 + fwd * (size[2] / 2 - 0.08) + U * (size[1] / 2 + 0.01)
            else:
                # Hanging low from the hand: the case must clear the bumper, so step back until its front
                # is 3 cm behind the car's rearmost point at the case's height and width.
                hang = body.palm(sec, heads, W0, p0) - np.array([0.0, size[1] / 2 + 0.04, 0.0])
                case = (box_mesh(size)[0] + hang) @ R_bm.T + origin
                h_case, l_case = case @ U - ground, case @ L
                near = (
                    (vertices @ U - ground > h_case.min() - 0.05)
                    & (vertices @ U - ground < h_case.max() + 0.05)
                    & (proj_l > l_case.min() - 0.05)
                    & (proj_l < l_case.max() + 0.05)
                )
                if near.any():
                    origin = origin - max(0.0, (case @ F).max() - (proj_f[near].min() - 0.03)) * F
            # The primary hand rests on the nearer of the lid edge and the boot lip.
            shoulder = R_bm @ p0[body.bone(f"upperarm01.{s.primary}")] + origin
            target = min((lid_edge, lip), key=lambda q: float(np.linalg.norm(q - shoulder)))
        # ---- fine: arm IK to the part target (body frame), then the secondary hand where the motion asks.
        targets_b = {s.primary: R_bm.T @ (target - origin)}
        if case_centre is not None:
            handle = case_centre + U * (s.luggage_size[1] / 2 + 0.02) - R_bm[:, 2] * (s.luggage_size[2] / 2 - 0.12)
            targets_b[sec] = R_bm.T @ (handle - origin)
        if part == "bonnet" and frame.secondary_ik > 0.5:
            tb1 = targets_b[s.primary]
            cand_b = (closed[sel] - 0.06 * U - origin) @ R_bm  # body frame
            want = np.array([-tb1[0], tb1[1], tb1[2]])  # mirrored across the body's mid-plane
            targets_b[sec] = cand_b[np.argmin(np.linalg.norm(cand_b - want, axis=1))]
        for side, tb in targets_b.items() if frame.primary_ik > 0.5 else []:
            sgn = 1.0 if side == "L" else -1.0
            pole = np.array([0.6 * sgn, -1.0, -0.4])
            D = two_bone_ik(body, D, heads, side, tb, pole, trans)
        W, pj = body.forward_kinematics(D, heads, trans)
        palms_b = {side: body.palm(side, heads, W, pj) for side in ("L", "R")}
        miss = max((np.linalg.norm(palms_b[sd] - tb) for sd, tb in targets_b.items()), default=0.0)
        if frame.primary_ik > 0.5 and miss > cfg.ik_tolerance:
            last_reason = f"hand misses its target by {miss:.3f} m"
            rejected["reach"] += 1
            continue
        verts_b = body.skin(rest_v, heads, W, pj)
        posed = PosedBody(verts_b, pj, W, D, heads, body.keypoints(verts_b))
        placed = posed.transformed(R_bm, origin)
        # ---- luggage: a case hanging from the secondary palm (body axes).
        lug_v = lug_f = None
        test_pts = placed.vertices[stride_ids]
        exempt = np.zeros(len(test_pts), dtype=bool)
        hand_ids = set()
        for side in targets_b:
            hand_ids.update(body.hand_vertices(side).tolist())
        hand_mask = np.isin(stride_ids, np.fromiter(hand_ids, dtype=np.int64)) if hand_ids else exempt
        exempt |= hand_mask
        if s.luggage_size is not None:
            v0, lug_f = box_mesh(s.luggage_size)
            if case_centre is not None:
                lug_v = v0 @ R_bm.T + case_centre
            else:
                hang = palms_b[sec] - np.array([0.0, s.luggage_size[1] / 2 + 0.04, 0.0])
                lug_v = (v0 + hang) @ R_bm.T + origin
            lug_pts, _ = sample_surface(lug_v, lug_f, 0.04)
            test_pts = np.concatenate([test_pts, lug_pts])
            exempt = np.concatenate([exempt, np.zeros(len(lug_pts), dtype=bool)])
            if ((lug_v @ U) - ground).min() < 0.0:
                last_reason = "luggage below the ground"
                rejected["luggage_ground"] += 1
                continue
        bad = collider.penetrating(test_pts, cfg.tolerance, part_exempt=exempt)
        if bad.any():
            last_reason = f"{int(bad.sum())} body/luggage points penetrate the car"
            rejected["collision"] += 1
            continue
        targets = {sd: R_bm @ tb + origin for sd, tb in targets_b.items()}
        palms = {sd: R_bm @ palms_b[sd] + origin for sd in targets_b}
        return Placement(
            placed, targets, palms, s, attempt, (R_bm, origin), lug_v, lug_f, ground, extra={"rejected": dict(rejected)}
        )
    raise PlacementError(
        f"{parts.model}/{part}: no valid placement in {cfg.max_tries} tries "
        f"(rejected: {dict(rejected)}; last: {last_reason})"
    )


#: A collider placed in the scene for :func:`place_bystander`: ``(R, t, collider, angle)``, the rigid map
#: ``q = R p + t`` of the bystander's car model frame into the collider's model frame, and the angle
#: (radians) its part is opened by (set right before each test: colliders are shared per model and part).
SceneCollider = tuple[np.ndarray, np.ndarray, CarCollider, float]


def _footprint_point(box: tuple[float, float, float, float], gap: float, rng: np.random.Generator):
    """A point ``(f, l)`` on the footprint box ``(f_min, f_max, l_min, l_max)`` grown by ``gap`` (uniform
    along its perimeter)."""
    f0, f1, l0, l1 = box[0] - gap, box[1] + gap, box[2] - gap, box[3] + gap
    u = rng.uniform(0.0, 2.0 * ((f1 - f0) + (l1 - l0)))
    for length, point in (
        (f1 - f0, lambda a: (f0 + a, l1)),  # the car's left side
        (f1 - f0, lambda a: (f1 - a, l0)),  # its right side
        (l1 - l0, lambda a: (f1, l1 - a)),  # in front
        (l1 - l0, lambda a: (f0, l0 + a)),  # behind
    ):
        if u <= length:
            return point(u)
        u -= length
    return f0, l0


def _penetrates(scene_collider: SceneCollider, points: np.ndarray, tolerance: float) -> bool:
    R, t, collider, angle = scene_collider
    collider.set_angle(angle)
    return bool(collider.penetrating(points @ np.asarray(R).T + t, tolerance).any())


def place_bystander(
    body: BodyModel,
    sample_fn,
    vertices: np.ndarray,
    frame: dict,
    rng: np.random.Generator,
    colliders: list[SceneCollider],
    avoid: np.ndarray | None = None,
    in_view=None,
    config: PlacementConfig | None = None,
) -> Placement:
    """Place a bystander: a body standing or walking on the ground beside a car without interacting with it
    (all in that car's model frame).

    The feet's centre is drawn uniformly on the perimeter of the car's footprint box (along ``front`` and
    ``left``) grown by ``config.bystander_gap``; the body faces a uniform random direction. A candidate is
    rejected when its feet come within ``config.bystander_clearance`` (on the ground) of a point of ``avoid``
    (opened parts, other people), when ``in_view`` says it is out of view, or when the body penetrates any of
    ``colliders`` (every car near it, opened parts included) by more than ``config.tolerance``.

    Args:
        body: the body model. sample_fn: ``sample_fn(rng) -> MotionSample`` (a ``BYSTANDER_MOTIONS`` pose).
        vertices: (V, 3) the car (model frame, metres); ``frame``: its part annotation's front/left/up.
        colliders: see :data:`SceneCollider`. avoid: (M, 3) points (this model frame) or None.
        in_view: ``in_view(vertices (N, 3) model frame) -> bool``, or None to accept any.
    Returns:
        a :class:`Placement` with no targets, palms or luggage.
    Raises:
        PlacementError: after ``config.max_tries`` candidates failed.
    """
    cfg = config or PlacementConfig()
    vertices = np.asarray(vertices, dtype=np.float64)
    F, L, U = car_axes(frame)
    ground = float((vertices @ U).min())
    box = (
        float((vertices @ F).min()),
        float((vertices @ F).max()),
        float((vertices @ L).min()),
        float((vertices @ L).max()),
    )
    avoid_fl = None if avoid is None or not len(avoid) else np.stack([avoid @ F, avoid @ L], axis=1)
    stride_ids = np.arange(0, len(body.rest_vertices), cfg.collision_stride)
    rejected: Counter = Counter()
    last_reason = "no candidate drawn"
    for attempt in range(1, cfg.max_tries + 1):
        s = sample_fn(rng)
        along, across = _footprint_point(box, rng.uniform(*cfg.bystander_gap), rng)
        yaw = rng.uniform(0.0, 2.0 * np.pi)
        if avoid_fl is not None and np.linalg.norm(avoid_fl - [along, across], axis=1).min() < cfg.bystander_clearance:
            last_reason = "too near an opened part or a person"
            rejected["clearance"] += 1
            continue
        facing = np.cos(yaw) * F + np.sin(yaw) * L
        R_bm = np.column_stack([np.cross(U, facing), U, facing])  # body (x left, y up, z forward) -> model
        origin = along * F + across * L + ground * U
        rest_v, heads = body.shaped(s.betas)
        D = frame_rotations(body, s.frame, s.primary, heads)
        W, pj = body.forward_kinematics(D, heads, feet_on_ground(body, rest_v, heads, D))
        verts_b = body.skin(rest_v, heads, W, pj)
        placed = PosedBody(verts_b, pj, W, D, heads, body.keypoints(verts_b)).transformed(R_bm, origin)
        if in_view is not None and not in_view(placed.vertices):
            last_reason = "out of view"
            rejected["view"] += 1
            continue
        pts = placed.vertices[stride_ids]
        if any(_penetrates(c, pts, cfg.tolerance) for c in colliders):
            last_reason = "the body penetrates a car"
            rejected["collision"] += 1
            continue
        return Placement(
            placed, {}, {}, s, attempt, (R_bm, origin), None, None, ground, extra={"rejected": dict(rejected)}
        )
    raise PlacementError(
        f"bystander: no valid placement in {cfg.max_tries} tries (rejected: {dict(rejected)}; last: {last_reason})"
    )


__all__ = [
    "CarCollider",
    "CarSolid",
    "Placement",
    "PlacementConfig",
    "PlacementError",
    "place_body",
    "place_bystander",
    "car_axes",
    "feet_on_ground",
    "two_bone_ik",
    "box_mesh",
    "sample_surface",
    "MOTIONS",
    "MOTION_PARTS",
]
