"""``vusnet-bench vhi``: milliseconds per synthesised human (VHI data) at ApolloCar3D half resolution.

Scenes: a real ApolloCar3D model (``../shared/apollocar3d``; else a box-shaped stand-in car) posed with
a real pose, one part opened, rasterised with :mod:`augment.raster` and shaded under an environment map;
then :func:`augment.human.synth.add_human` adds a person. Timed: the whole ``add_human`` call (pose,
texture, rendering, labels) per human, after one warm-up, drawing into a fresh copy of the scene made
outside the timed region (``inplace=True``, as the VUS edit's ``add_people`` does); the colliders of the car
are built once per (model, part) and cached, as in the DataLoader workers, and are not timed.

Options: ``repeat=N`` humans per part (default 10), ``out=FILE`` JSON (``ms_per_human.median`` and
per-stage medians), ``preview=FILE`` a PNG of a few humans, ``seed=S``.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from augment.camera import APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, pose_to_rt, scale_intrinsics
from augment.io import write_image
from augment.parts import load_parts
from augment.raster import rasterize
from augment.shading import EnvMap, linear_to_srgb, shade
from vusnet.bench.common import median, parse_kv, print_table, write_json
from vusnet.paths import PROJECT_ROOT, SHARED_DIR

FIXTURE = PROJECT_ROOT / "tests" / "fixtures" / "human_parts_xiandai-suonata.json"
MODEL = "xiandai-suonata"
#: Real poses from ../shared/apollocar3d/car_poses (file, index): cars to the camera's right/left at 11-15 m.
POSES = (
    ("180116_053953097_Camera_5.json", 9),
    ("180116_053947113_Camera_5.json", 43),
    ("180116_053949115_Camera_5.json", 2),
)


def load_scene_car(name: str = MODEL):
    from datamodules.apollocar3d import load_car_model

    path = SHARED_DIR / "apollocar3d" / "car_models_json" / f"{name}.json"
    if not path.exists():
        raise SystemExit(f"{path} not found: the VHI benchmark needs the real car models in ../shared")
    model = load_car_model(path)
    parts = load_parts(FIXTURE, len(model.faces))
    return model, parts


def real_pose(file: str, car_id: int) -> np.ndarray:
    from datamodules.apollocar3d import load_car_poses

    for c in load_car_poses(SHARED_DIR / "apollocar3d" / "car_poses" / file):
        if c.car_id == car_id:
            return c.pose
    raise SystemExit(f"{file}: no car_id {car_id}")


def render_scene(
    model,
    parts,
    part: str,
    angle: float,
    pose: np.ndarray,
    K: np.ndarray,
    size: tuple[int, int],
    env: EnvMap,
    rng: np.random.Generator,
):
    """A stand-in for a VUS-edited image: ground gradient + the posed car with ``part`` opened.

    Returns ``image (H, W, 3) uint8, depth (H, W) float32, car_mask (H, W) bool``.
    """
    from augment.human.synth import opened_car_mesh

    W, H = size
    R, t = pose_to_rt(pose)
    v, f = opened_car_mesh(model.vertices, model.faces, parts, part, angle)
    vc = v @ R.T + t
    r = rasterize(vc, f, K, H, W, mesh_id=0)
    rows = np.linspace(0.55, 0.35, H)[:, None, None]
    img = np.broadcast_to(rows * np.array([0.55, 0.55, 0.58]), (H, W, 3)).astype(np.float64)
    img = img * (1 + rng.normal(0, 0.02, (H, W, 1)))
    m = r.face_id >= 0
    tri = vc[f[r.face_id[m]]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ys, xs = np.nonzero(m)
    from augment.camera import pixel_rays

    rays = pixel_rays(np.column_stack([xs, ys]).astype(np.float64), K)
    view = -rays / np.linalg.norm(rays, axis=1, keepdims=True)
    is_part = np.isin(r.face_id[m], parts.parts[part].faces)
    alb = np.where(is_part[:, None], [0.45, 0.05, 0.04], [0.5, 0.06, 0.05])
    rgb = shade(n, view, alb, env, specular=0.05, roughness=0.35)
    out = linear_to_srgb(img)
    out[m] = linear_to_srgb(rgb)
    return out, r.depth.copy(), m


def main(argv: list[str]) -> dict:
    from augment.human.body import load_body_model
    from augment.human.placement import PlacementError
    from augment.human.synth import HumanConfig, VehicleInScene, add_human

    opts = parse_kv(argv, {"repeat": 10, "out": "", "preview": "", "seed": 0})
    W, H = APOLLO_IMAGE_SIZE[0] // 2, APOLLO_IMAGE_SIZE[1] // 2
    K = scale_intrinsics(APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, (W, H))
    model, parts = load_scene_car()
    body = load_body_model()
    env = EnvMap.sky(sun_direction=[0.35, -0.8, -0.45], rng=np.random.default_rng(opts["seed"]))
    rng = np.random.default_rng(opts["seed"])
    cases = [("door_fl", 0), ("trunk", 2), ("door_fl", 1), ("bonnet", 2)]
    per_stage: dict[str, list[float]] = {}
    totals: list[float] = []
    failures: list[float] = []
    tries: list[int] = []
    previews = []
    for part, pi in cases:
        pose = real_pose(*POSES[pi])
        R, t = pose_to_rt(pose)
        angle = np.deg2rad(60.0 if part.startswith("door") else 65.0)
        image, depth, car_mask = render_scene(model, parts, part, angle, pose, K, (W, H), env, rng)
        car = VehicleInScene(model.name, model.vertices, model.faces, R, t, parts, annotation_id=1)
        cfg = HumanConfig()
        add_human(
            image, depth, K, car, part, angle, env, np.random.default_rng(999), cfg, car_mask=car_mask, body=body
        )  # warm-up: numba, collider build
        for i in range(opts["repeat"]):
            img_i, depth_i = image.copy(), depth.copy()
            t0 = time.perf_counter()
            try:
                res = add_human(
                    img_i, depth_i, K, car, part, angle, env, rng, cfg, car_mask=car_mask, body=body, inplace=True
                )
            except PlacementError:  # counted, and its time goes into the failures' figure
                failures.append((time.perf_counter() - t0) * 1e3)
                continue
            totals.append(res.timings["total"])
            tries.append(res.placement.tries)
            for k, v in res.timings.items():
                if k != "total":
                    per_stage.setdefault(k, []).append(v)
            if i == 0:
                previews.append((image, res))
    stages = {k: median(v) for k, v in per_stage.items()}
    rows = [[k, v] for k, v in stages.items()] + [["total (ms per human)", median(totals)]]
    print(
        f"VHI synthesis at {W}x{H}, {len(totals)} humans, {len(failures)} placements failed "
        f"(median {median(failures) if failures else 0:.0f} ms each); placement tries: median "
        f"{median(tries):.0f}, max {max(tries)}"
    )
    print_table(["stage", "median ms"], rows)
    result = {
        "image_size": [W, H],
        "humans": len(totals),
        "ms_per_human": {"median": median(totals), "min": float(min(totals)), "max": float(max(totals))},
        "stages_ms_median": stages,
        "placement_failures": len(failures),
        "placement_tries_median": median(tries),
        "paper_s_per_human": 3.6,
    }
    write_json(result, "vhi", opts["out"] or None)
    if opts["preview"]:
        write_preview(previews, Path(opts["preview"]))
    return result


def write_preview(previews, path: Path) -> None:
    """Crops around each person (box, keypoints drawn on the right half) tiled into one PNG."""
    tiles = []
    for image, res in previews:
        x, y, w, h = (int(round(c)) for c in res.bbox)
        m = max(w, h)
        cx, cy = x + w // 2, y + h // 2
        s = int(m * 1.6)
        x0, y0 = max(0, cx - s // 2), max(0, cy - s // 2)
        x1, y1 = min(image.shape[1], x0 + s), min(image.shape[0], y0 + s)
        clean = res.image[y0:y1, x0:x1].copy()
        ann = clean.copy()
        cv2.rectangle(ann, (x - x0, y - y0), (x - x0 + w, y - y0 + h), (255, 0, 255), 1)
        for kx, ky, kv in res.keypoints:
            if kv > 0:
                cv2.circle(
                    ann, (int(round(kx - x0)), int(round(ky - y0))), 2, (0, 255, 0) if kv == 2 else (255, 160, 0), -1
                )
        pair = np.concatenate([clean, ann], axis=1)
        tiles.append(cv2.resize(pair, (800, int(800 * pair.shape[0] / pair.shape[1]))))
    hmax = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, hmax - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    grid = np.concatenate(tiles[:2], axis=1) if len(tiles) >= 2 else tiles[0]
    if len(tiles) >= 4:
        grid = np.concatenate([grid, np.concatenate(tiles[2:4], axis=1)], axis=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_image(path, grid)
    print(f"wrote {path}")
