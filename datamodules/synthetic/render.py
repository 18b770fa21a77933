"""Render one synthetic scene: road, sky, roadside structures and posed cars in one depth buffer.

Everything is drawn with the project rasteriser (``augment.raster``) and shaded with ``augment.shading``
under the scene's environment map. The road plane is intersected analytically per pixel and seeds the
depth buffer, so cars and structures are depth-tested against it; cars get mesh ids ``0..N-1`` and
structures ``STRUCTURE_MESH_ID + k``, so a car's instance mask is exactly ``raster.mesh_id == index``.

Shading: per-face materials (``cars.MATERIALS``), smooth vertex normals, back faces (the inside of the body
seen through an opening, the reverse side of an opened part) as grey interior trim with ambient occlusion;
lit lamps are emissive with a small glow. The road gets asphalt texture, lane markings, a kerb and
pavement, box-shaped sun shadows of cars and structures, and a contact shadow under each car.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from augment.camera import model_to_camera, pixel_rays, pose_to_rt, rotate_about_hinge
from augment.parts import PartAnnotation
from augment.raster import Raster, rasterize, vertex_normals
from augment.shading import EnvMap, linear_to_srgb, shade, srgb_to_linear
from augment.vocab import LIGHT_STATE_PARTS, NUM_STATES, PART_NAMES, PART_OPEN_STATE, STATE_INDEX
from datamodules.apollocar3d import CarModel
from datamodules.synthetic.cars import MAT
from datamodules.synthetic.poses import Road

STRUCTURE_MESH_ID = 1000

# material -> (albedo rgb linear or None for the car's paint, F0, roughness)
_MATERIAL_PARAMS = {
    MAT["paint"]: (None, 0.05, 0.28),
    MAT["glass"]: ((0.015, 0.018, 0.022), 0.09, 0.06),
    MAT["tyre"]: ((0.025, 0.025, 0.025), 0.02, 0.85),
    MAT["rim"]: ((0.45, 0.45, 0.47), 0.55, 0.35),
    MAT["headlight"]: ((0.55, 0.56, 0.58), 0.35, 0.12),
    MAT["taillight"]: ((0.30, 0.015, 0.015), 0.10, 0.15),
    MAT["plastic"]: ((0.035, 0.035, 0.038), 0.03, 0.55),
    MAT["interior"]: ((0.16, 0.16, 0.16), 0.02, 0.80),
}
_INTERIOR = (np.array([0.17, 0.17, 0.17]), 0.02, 0.75)
_TURN = np.array([1.0, 0.45, 0.03]) * 5.0
_STOP = np.array([1.0, 0.03, 0.02]) * 5.0


@dataclass
class CarAsset:
    """A car model ready to render: mesh, parts, per-face materials and per-face part index.

    ``vertices`` may differ from ``model.vertices`` by having movable parts' vertices duplicated (so parts
    can turn without tearing the body); faces and their order are those of the model file.
    """

    car_id: int
    model: CarModel
    parts: PartAnnotation
    materials: np.ndarray  # (F,) int8
    vertices: np.ndarray = field(init=False)
    faces: np.ndarray = field(init=False)
    face_part: np.ndarray = field(init=False)  # (F,) int16 index into PART_NAMES, -1 body
    part_vertices: dict = field(init=False)

    def __post_init__(self):
        V = np.asarray(self.model.vertices, dtype=np.float64)
        F = np.asarray(self.model.faces, dtype=np.int64).copy()
        self.face_part = self.parts.face_labels(len(F))
        chunks, total = [V], len(V)
        self.part_vertices = {}
        for name in self.parts.movable():
            fidx = self.parts.parts[name].faces
            used = np.unique(F[fidx])
            shared = np.isin(used, np.unique(np.delete(F, fidx, axis=0)))
            if shared.any():  # real models: part faces share vertices with the body
                lut = np.arange(total)
                lut[used[shared]] = total + np.arange(int(shared.sum()))
                F[fidx] = lut[F[fidx]]
                chunks.append(V[used[shared]])
                total += int(shared.sum())
            self.part_vertices[name] = np.unique(F[fidx])
        self.vertices = np.concatenate(chunks)
        self.faces = F

    @property
    def bottom_y(self) -> float:
        """Model y of the wheel bottoms (model y points down)."""
        return float(self.model.vertices[:, 1].max())

    def opened_vertices(self, opened: dict[str, float]) -> np.ndarray:
        """(V', 3) model-frame vertices with each ``opened`` part turned by its angle (radians) about its hinge."""
        V = self.vertices.copy()
        for name, angle in opened.items():
            part = self.parts.parts[name]
            idx = self.part_vertices[name]
            V[idx] = rotate_about_hinge(V[idx], part.hinge.origin, part.hinge.direction, angle)
        return V


@dataclass
class CarInstance:
    """A car in a scene. ``opened``: {movable part: angle, radians}; ``lights``: lit light-state items."""

    asset: CarAsset
    pose: np.ndarray
    paint: np.ndarray  # (3,) linear albedo
    opened: dict[str, float] = field(default_factory=dict)
    lights: tuple[str, ...] = ()

    def state_vector(self) -> np.ndarray:
        s = np.zeros(NUM_STATES, dtype=np.int64)
        for name in self.opened:
            s[STATE_INDEX[PART_OPEN_STATE[name]]] = 1
        for item in self.lights:
            s[STATE_INDEX[item]] = 1
        return s

    def state_parts(self) -> list[str]:
        """Parts in a non-default state (opened or lit), in PART_NAMES order."""
        names = set(self.opened)
        for item in self.lights:
            names.update(LIGHT_STATE_PARTS[item])
        return [n for n in PART_NAMES if n in names and n in self.asset.parts.parts]


@dataclass
class Structure:
    """A roadside box (building, tree crown, trunk, pole): centre (x, y, z) in road coordinates with y
    measured down from the road surface (so a box standing on the road has centre y = -half y), half
    extents, yaw about road-down, linear albedo, and whether it has a window pattern."""

    centre: np.ndarray
    half: np.ndarray
    yaw: float
    albedo: np.ndarray
    windows: bool = False


@dataclass
class Scene:
    K: np.ndarray
    size: tuple[int, int]  # (W, H)
    road: Road
    env: EnvMap
    cars: list[CarInstance]
    structures: list[Structure]
    road_half_width: float
    lane_width: float
    asphalt: np.ndarray  # (3,) linear
    noise_seed: int
    background: np.ndarray | None = None  # (H, W, 3) uint8 photo, replaces sky/road/structures


@dataclass
class RenderResult:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    raster: Raster
    instance_masks: list[np.ndarray]  # per car (H, W) bool, visible pixels
    part_masks: list[np.ndarray]  # per car (H, W) bool, visible pixels of its parts in non-default state


def _ground(st: Structure, road: Road) -> np.ndarray:
    """A structure's centre in road coordinates (origin at the camera)."""
    return st.centre + np.array([0.0, road.camera_height, 0.0])


def _box_mesh(centre_cam: np.ndarray, axes_cam: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    V = centre_cam + (corners * half) @ axes_cam.T
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    F = np.array([t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    flip = np.sum(n * (V[F].mean(1) - centre_cam), axis=1) < 0
    F[flip] = F[flip][:, ::-1]
    return V, F


_RAY_CACHE: dict = {}


def _pixel_rays(K: np.ndarray, W: int, H: int) -> np.ndarray:
    """(H*W, 3) float64 ``K^-1 (u, v, 1)`` of every pixel centre, row-major; cached per camera."""
    key = (np.asarray(K, dtype=np.float64).tobytes(), W, H)
    if key not in _RAY_CACHE:
        if len(_RAY_CACHE) > 4:
            _RAY_CACHE.clear()
        cols, rows = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        rays = pixel_rays(np.column_stack([cols.ravel(), rows.ravel()]), K)
        rays.setflags(write=False)
        _RAY_CACHE[key] = rays
    return _RAY_CACHE[key]


def _structures_mesh(structures: list[Structure], road: Road):
    """All roadside boxes as one camera-frame mesh: vertices, faces and the box index of each face."""
    if not structures:
        return None
    Vs, Fs, owner = [], [], []
    n = 0
    for k, st in enumerate(structures):
        c, s = np.cos(st.yaw), np.sin(st.yaw)
        axes_road = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        Vb, Fb = _box_mesh(road.R @ _ground(st, road), road.R @ axes_road, st.half)
        Vs.append(Vb)
        Fs.append(Fb + n)
        owner.append(np.full(len(Fb), k))
        n += len(Vb)
    return np.concatenate(Vs), np.concatenate(Fs), np.concatenate(owner)


def _hash_noise(x: np.ndarray, y: np.ndarray, seed: int, scale: float) -> np.ndarray:
    """Deterministic value noise in [0, 1) on a lattice of spacing ``scale`` (bilinear)."""
    gx, gy = x / scale, y / scale
    x0, y0 = np.floor(gx), np.floor(gy)
    fx, fy = gx - x0, gy - y0

    def h(ix, iy):
        v = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (seed * 83492791)
        v = (v ^ (v >> 13)) * 1274126177
        return ((v ^ (v >> 16)) & 0xFFFF) / 65536.0

    a, b = h(x0, y0), h(x0 + 1, y0)
    c, d = h(x0, y0 + 1), h(x0 + 1, y0 + 1)
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def _shadow_mask(boxes, road: Road, sun_road: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) float32 in [0, 1], 1 where the road is in the sun shadow of one of the oriented boxes.

    Each box (centre in road coordinates, half extents, yaw) is projected along the sun onto the road
    plane; the convex hull of its corners is a polygon on the plane, which maps to a polygon in the image.
    """
    W, H = size
    mask = np.zeros((H, W), dtype=np.uint8)
    if sun_road[1] > -0.05:  # sun at the horizon: no usable shadows
        return mask.astype(np.float32)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    hc = road.camera_height
    for centre, half, yaw in boxes:
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        P = centre + (corners * half) @ R.T
        t = (hc - P[:, 1]) / (-sun_road[1])
        G = P - t[:, None] * sun_road
        hull = cv2.convexHull(G[:, [0, 2]].astype(np.float32)).reshape(-1, 2).astype(np.float64)
        hull[:, 1] = np.maximum(hull[:, 1], 0.5)  # keep in front of the camera
        cam = road.to_camera(hull)
        uv = cam @ K.T
        uv = uv[:, :2] / uv[:, 2:3]
        if not np.all(np.isfinite(uv)):
            continue
        uv = np.clip(uv, -4 * W, 5 * W)
        cv2.fillPoly(mask, [np.round(uv * 4).astype(np.int32)], 255, lineType=cv2.LINE_AA, shift=2)
    return mask.astype(np.float32) / 255.0


def _footprint_distance(points_road: np.ndarray, centre_xz, half_xz, yaw) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    dx = points_road[:, 0] - centre_xz[0]
    dz = points_road[:, 2] - centre_xz[1]
    lx = c * dx - s * dz
    lz = s * dx + c * dz
    qx = np.maximum(np.abs(lx) - half_xz[0], 0)
    qz = np.maximum(np.abs(lz) - half_xz[1], 0)
    return np.hypot(qx, qz)


def _car_box_road(car: CarInstance, road: Road):
    """Oriented bounding box of a car in road coordinates: centre, half extents, yaw."""
    V = car.asset.model.vertices
    R_g, t_g = pose_to_rt(car.pose)
    lo, hi = V.min(0), V.max(0)
    centre_cam = R_g @ ((lo + hi) / 2) + t_g
    centre = road.from_camera(centre_cam[None])[0]
    front = road.from_camera((R_g @ np.array([0.0, 0.0, 1.0]))[None])[0]
    yaw = float(np.arctan2(front[0], front[2]))
    return centre, (hi - lo) / 2, yaw


def render_scene(scene: Scene) -> RenderResult:
    """Render ``scene``; returns the sRGB image, the shared raster and per-car masks."""
    W, H = scene.size
    K = scene.K
    env = scene.env
    road = scene.road
    raster = Raster.empty(H, W)
    rays = _pixel_rays(K, W, H)  # (HW, 3), z = 1
    rays_road = rays @ road.R
    # road plane y_road = camera_height: t = h / ray_y (ray z = 1 in camera, so depth = t)
    with np.errstate(divide="ignore"):
        t_road = np.where(rays_road[:, 1] > 1e-4, road.camera_height / rays_road[:, 1], np.inf)
    t_road = np.where(t_road < 5000.0, t_road, np.inf)
    if scene.background is None:
        raster.depth[:] = t_road.reshape(H, W).astype(np.float32)
        struct_mesh = _structures_mesh(scene.structures, road)
        if struct_mesh is not None:
            rasterize(struct_mesh[0], struct_mesh[1], K, H, W, out=raster, mesh_id=STRUCTURE_MESH_ID)
    posed = []
    for i, car in enumerate(scene.cars):
        Vm = car.asset.opened_vertices(car.opened)
        Vc = model_to_camera(Vm, car.pose)
        posed.append(Vc)
        rasterize(Vc, car.asset.faces, K, H, W, out=raster, mesh_id=i)

    out = np.zeros((H * W, 3), dtype=np.float64)
    mesh = raster.mesh_id.ravel()
    depth = raster.depth.ravel().astype(np.float64)
    sun_road = road.from_camera(env.sun_direction[None])[0]
    car_boxes = [_car_box_road(c, road) for c in scene.cars]

    if scene.background is None:
        # --- sky
        sky = ~np.isfinite(depth)
        # rays between the road's horizon and the map's (camera-level) horizon show the horizon colour
        d_sky = rays[sky].copy()
        d_sky[:, 1] = np.minimum(d_sky[:, 1], -0.02)
        out[sky] = env.radiance(d_sky / np.linalg.norm(d_sky, axis=1, keepdims=True))
        # --- road
        g = (mesh < 0) & np.isfinite(depth)
        P = rays_road[g] * depth[g, None]
        x, z = P[:, 0], P[:, 2]
        n1 = _hash_noise(x, z, scene.noise_seed, 0.35)
        n2 = _hash_noise(x, z, scene.noise_seed + 1, 2.5)
        alb = scene.asphalt[None, :] * (0.8 + 0.25 * n1[:, None] + 0.15 * n2[:, None])
        hw, lw = scene.road_half_width, scene.lane_width
        lane_u = (x + hw) / lw
        near_line = np.abs(lane_u - np.round(lane_u)) * lw < 0.07
        dashed = (np.mod(z, 9.0) < 3.0) | (np.abs(np.abs(x) - hw) < 0.2)
        inside = np.abs(x) < hw + 0.1
        paint = near_line & dashed & inside
        alb[paint] = np.array([0.62, 0.62, 0.58]) * (0.85 + 0.15 * n1[paint, None])
        kerb = (np.abs(x) > hw + 0.1) & (np.abs(x) < hw + 0.35)
        walk = np.abs(x) >= hw + 0.35
        alb[kerb] = np.array([0.45, 0.44, 0.42])
        tile = (np.mod(x, 1.2) < 0.04) | (np.mod(z, 1.2) < 0.04)
        alb[walk] = np.array([0.30, 0.29, 0.27]) * (0.85 + 0.3 * n1[walk, None])
        alb[walk & tile] *= 0.6
        Pg = np.column_stack([x, np.full_like(x, road.camera_height), z])
        boxes = [(cen, half * np.array([0.92, 0.9, 0.95]), yaw) for cen, half, yaw in car_boxes]
        boxes += [(_ground(st, road), st.half, st.yaw) for st in scene.structures]
        vis = 1.0 - _shadow_mask(boxes, road, sun_road, K, (W, H)).ravel()[g]
        ao = np.ones(len(x))
        for cen, half, yaw in car_boxes:
            dist = _footprint_distance(Pg, (cen[0], cen[2]), (half[0] * 0.95, half[2] * 0.97), yaw)
            ao *= 1.0 - 0.8 * np.exp(-((dist / 0.35) ** 2))
        # the road is one plane: its sky irradiance and sun cosine are constants (Lambert; a rough road's
        # specular is negligible next to it)
        up_cam = -road.R[:, 1]
        e_sky = env.irradiance(up_cam[None])[0]
        e_sun = max(float(up_cam @ env.sun_direction), 0.0) * env.sun_irradiance
        out[g] = alb / np.pi * (ao[:, None] * e_sky[None] + vis[:, None] * e_sun[None])
        # --- structures
        m = mesh == STRUCTURE_MESH_ID
        if m.any():
            Vb, Fb, box_of_face = struct_mesh
            fid = raster.face_id.ravel()[m]
            fn = np.cross(Vb[Fb[:, 1]] - Vb[Fb[:, 0]], Vb[Fb[:, 2]] - Vb[Fb[:, 0]])
            fn /= np.linalg.norm(fn, axis=1, keepdims=True)
            Pc = rays[m] * depth[m, None]
            box = box_of_face[fid]
            alb = np.array([st.albedo for st in scene.structures])[box]
            has_win = np.array([st.windows for st in scene.structures])[box]
            if has_win.any():
                Pr = road.from_camera(Pc[has_win])
                cen = np.array([_ground(st, road) for st in scene.structures])[box[has_win]]
                half_y = np.array([st.half[1] for st in scene.structures])[box[has_win]]
                local = Pr - cen  # windowed boxes are axis-aligned (yaw 0)
                along = local[:, 0] + local[:, 2]  # one of them is constant on a facade
                hgt = half_y - local[:, 1]  # height above the box bottom
                win = (np.mod(along, 3.0) < 1.6) & (np.mod(hgt, 3.2) < 1.7) & (hgt > 1.0) & (hgt < 2 * half_y - 0.8)
                sub = alb[has_win]
                sub[win] = np.array([0.05, 0.06, 0.08])
                alb[has_win] = sub
            ndl = fn[fid] @ env.sun_direction
            view = -Pc / np.linalg.norm(Pc, axis=1, keepdims=True)
            out[m] = shade(
                fn[fid], view, alb, env, specular=0.04, roughness=0.7, sun_visibility=(ndl > 0).astype(float)
            )
        # aerial perspective: distant surfaces fade towards the horizon colour
        horizon = env.radiance(np.array([[0.0, 0.0, 1.0]]))[0]
        far = np.isfinite(depth)
        fog = 1.0 - np.exp(-depth[far] / 260.0)
        out[far] = out[far] * (1 - fog[:, None]) + horizon * fog[:, None]
    else:
        bg = srgb_to_linear(scene.background).reshape(-1, 3).astype(np.float64)
        out[:] = bg
        # contact shadows of the cars on the photo, where the road would be
        g = (mesh < 0) & np.isfinite(t_road)
        Pg = rays_road[g] * t_road[g, None]
        ao = np.ones(int(g.sum()))
        for cen, half, yaw in car_boxes:
            dist = _footprint_distance(Pg, (cen[0], cen[2]), (half[0] * 0.95, half[2] * 0.97), yaw)
            ao *= 1.0 - 0.7 * np.exp(-((dist / 0.35) ** 2))
        out[g] *= ao[:, None]

    glow = np.zeros((H, W, 3), dtype=np.float64)
    instance_masks, part_masks = [], []
    fid_all = raster.face_id.ravel()
    back_all = raster.backface.ravel()
    bary_all = raster.bary.reshape(-1, 3).astype(np.float64)
    for i, car in enumerate(scene.cars):
        m = mesh == i
        instance_masks.append(m.reshape(H, W))
        state_ids = [PART_NAMES.index(n) for n in car.state_parts()]
        fid = fid_all[m]
        fpart = car.asset.face_part[fid]
        part_masks.append(np.zeros(H * W, bool))
        part_masks[-1][np.nonzero(m)[0][np.isin(fpart, state_ids)]] = True
        part_masks[-1] = part_masks[-1].reshape(H, W)
        if not m.any():
            continue
        Vc, F = posed[i], car.asset.faces
        vn = vertex_normals(Vc, F)
        tri = F[fid]
        b = bary_all[m]
        nrm = vn[tri[:, 0]] * b[:, 0:1] + vn[tri[:, 1]] * b[:, 1:2] + vn[tri[:, 2]] * b[:, 2:3]
        Pc = rays[m] * depth[m, None]
        view = -Pc / np.linalg.norm(Pc, axis=1, keepdims=True)
        mat = car.asset.materials[fid].astype(np.int64)
        n_px = len(fid)
        alb = np.empty((n_px, 3))
        f0 = np.empty(n_px)
        rough = np.empty(n_px)
        ao = np.ones(n_px)
        for mid, (a, sp, r) in _MATERIAL_PARAMS.items():
            sel = mat == mid
            alb[sel] = car.paint if a is None else a
            f0[sel] = sp
            rough[sel] = r
        back = back_all[m]
        interior = back | (mat == MAT["interior"])
        alb[interior] = _INTERIOR[0]
        f0[interior] = _INTERIOR[1]
        rough[interior] = _INTERIOR[2]
        ao[interior] = 0.45
        # underside and wheel wells get less sky
        up = -road.R[:, 1]
        ao *= np.clip(0.65 + 0.35 * (nrm @ up), 0.3, 1.0)
        emis = np.zeros((n_px, 3))
        for item in car.lights:
            col = _STOP if item == "taillight_stop" else _TURN
            for pname in LIGHT_STATE_PARTS[item]:
                if pname in car.asset.parts.parts:
                    emis[(fpart == PART_NAMES.index(pname)) & ~back] = col
        out[m] = shade(nrm, view, alb, env, specular=f0, roughness=rough, ambient_occlusion=ao, emission=emis)
        lit = np.zeros(H * W, bool)
        lit[np.nonzero(m)[0][emis.sum(1) > 0]] = True
        if lit.any():
            gl = np.zeros((H * W, 3))
            gl[lit] = emis[emis.sum(1) > 0] * 0.25
            glow += gl.reshape(H, W, 3)
    img = out.reshape(H, W, 3)
    if glow.any():
        sigma = max(1.0, W / 500)
        img = img + cv2.GaussianBlur(glow.astype(np.float32), (0, 0), sigmaX=sigma).astype(np.float64)
    # mild sensor noise, fixed by the scene's seed so paired renders share it
    noise = np.random.default_rng(scene.noise_seed).normal(0.0, 0.004, size=(H, W, 1))
    img = img * 1.05 + noise
    return RenderResult(image=linear_to_srgb(img), raster=raster, instance_masks=instance_masks, part_masks=part_masks)
