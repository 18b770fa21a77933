"""Small scenes for the editing tests: a box car with a door, bonnet and lamps, in the ApolloCar3D model
frame (x right, y down, z front), rendered with a shaded, textured look over a plain background."""

from __future__ import annotations

import numpy as np

from augment.camera import APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, scale_intrinsics
from augment.edit.scene import Scene, SceneCar
from augment.parts import Hinge, Part, PartAnnotation

HALF_W, HALF_H = 1692 // 4, 1355 // 4  # quarter of the ApolloCar3D half resolution: fast tests
K_SMALL = scale_intrinsics(APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, (HALF_W, HALF_H))

BOX = np.array([[-0.9, -0.7, -2.2], [0.9, 0.7, 2.2]])  # min, max corner


def _grid_face(origin, du, dv, nu, nv):
    """Vertices and faces of a planar grid origin + i/nu du + j/nv dv; normal = du x dv."""
    i, j = np.meshgrid(np.arange(nu + 1), np.arange(nv + 1), indexing="ij")
    v = origin + (i[..., None] / nu) * du + (j[..., None] / nv) * dv
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v.reshape(-1, 3), f


def box_car(cell: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices and (F, 3) faces of a subdivided box with outward normals (model frame)."""
    lo, hi = BOX
    size = hi - lo
    verts, faces, n = [], [], 0
    # (origin, du, dv) with du x dv pointing outwards.
    specs = []
    ex, ey, ez = np.eye(3)
    for axis in range(3):
        u_ax, v_ax = [a for a in range(3) if a != axis]
        du = np.eye(3)[u_ax] * size[u_ax]
        dv = np.eye(3)[v_ax] * size[v_ax]
        normal = np.cross(du, dv)
        # max side: outward normal +axis
        o_hi = lo.copy()
        o_hi[axis] = hi[axis]
        o_lo = lo.copy()
        if normal[axis] > 0:
            specs.append((o_hi, du, dv, u_ax, v_ax))
            specs.append((o_lo, dv, du, v_ax, u_ax))
        else:
            specs.append((o_hi, dv, du, v_ax, u_ax))
            specs.append((o_lo, du, dv, u_ax, v_ax))
    for origin, du, dv, ua, va in specs:
        nu = max(1, int(round(size[ua] / cell)))
        nv = max(1, int(round(size[va] / cell)))
        v, f = _grid_face(origin, du, dv, nu, nv)
        verts.append(v)
        faces.append(f + n)
        n += v.shape[0]
    return np.concatenate(verts), np.concatenate(faces)


def _select(vertices, faces, lo, hi, normal=None):
    c = vertices[faces].mean(axis=1)
    ok = np.all((c >= lo) & (c <= hi), axis=1)
    if normal is not None:
        tri = vertices[faces]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        ok &= nrm @ np.asarray(normal, float) > 0
    return np.flatnonzero(ok)


def box_car_parts(vertices, faces) -> PartAnnotation:
    """Door (front left, on -x), bonnet (top, front) and four lamps of :func:`box_car`."""
    lo, hi = BOX
    parts = {
        "door_fl": Part(
            "door_fl",
            "movable",
            _select(vertices, faces, [-1, -0.55, 0.0], [-0.85, 0.45, 1.0], [-1, 0, 0]),
            Hinge(np.array([lo[0], 0.0, 1.0]), np.array([0.0, 1.0, 0.0])),
            (0.0, 70.0),
        ),
        "bonnet": Part(
            "bonnet",
            "movable",
            _select(vertices, faces, [-0.8, -1, 1.2], [0.8, -0.65, 2.15], [0, -1, 0]),
            Hinge(np.array([0.0, lo[1], 1.2]), np.array([-1.0, 0.0, 0.0])),
            (0.0, 60.0),
        ),
        "headlight_left": Part(
            "headlight_left", "semantic", _select(vertices, faces, [-0.85, -0.4, 2.15], [-0.45, -0.1, 2.3], [0, 0, 1])
        ),
        "headlight_right": Part(
            "headlight_right", "semantic", _select(vertices, faces, [0.45, -0.4, 2.15], [0.85, -0.1, 2.3], [0, 0, 1])
        ),
        "taillight_left": Part(
            "taillight_left",
            "semantic",
            _select(vertices, faces, [-0.85, -0.4, -2.3], [-0.45, -0.1, -2.15], [0, 0, -1]),
        ),
        "taillight_right": Part(
            "taillight_right", "semantic", _select(vertices, faces, [0.45, -0.4, -2.3], [0.85, -0.1, -2.15], [0, 0, -1])
        ),
    }
    frame = {"front": np.array([0.0, 0, 1]), "left": np.array([-1.0, 0, 0]), "up": np.array([0.0, -1, 0])}
    return PartAnnotation(model="box-car", frame=frame, parts=parts)


_BOX_CACHE: dict = {}


def box_scene_car(pose, car_id: int = 0) -> SceneCar:
    if "v" not in _BOX_CACHE:
        v, f = box_car()
        _BOX_CACHE.update(v=v, f=f, parts=box_car_parts(v, f))
    return SceneCar(
        vertices=_BOX_CACHE["v"],
        faces=_BOX_CACHE["f"],
        pose=np.asarray(pose, float),
        parts=_BOX_CACHE["parts"],
        model="box-car",
        car_id=car_id,
    )


def pose_front_left(z: float = 9.0, x: float = -1.0, heading: float = 2.3) -> np.ndarray:
    """A pose showing the car's front-left side (door_fl and bonnet visible). ApolloCar3D poses turn a
    car's heading with "pitch" (about camera y); yaw = pi makes it upright."""
    return np.array([0.0, heading, np.pi, x, 1.0, z])


def make_scene(poses, size=(HALF_W, HALF_H), K=None, shade=True) -> Scene:
    from vusnet.bench.augment import render_shaded

    W, H = size
    K = K_SMALL if K is None else K
    cars = [box_scene_car(p, car_id=i) for i, p in enumerate(poses)]
    scene = Scene(image=np.zeros((H, W, 3), np.uint8), K=np.array(K), cars=cars)
    scene.image = render_shaded(scene)
    return scene
