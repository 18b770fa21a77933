"""``vusnet-bench augment``: speed of VUS editing per edited vehicle, by stage, and its fidelity.

Speed: real ApolloCar3D car models posed with real car_poses files (Camera_5 K scaled to the resolution),
every car of a pose file present, the cars that pass the sampler's filters edited (one or two movable parts
plus a light event). Source images are shaded renders of those cars over a plain background (real
ApolloCar3D images are not shipped). One core: numba and OpenCV limited to one thread.
Reported: median ms per edited vehicle of each stage (``augment.edit.STAGES``) and their total, at
ApolloCar3D half resolution (1692 x 1355) and at the training resolution (``train_width``).

Fidelity (``fidelity=true``): paired renders of the same car closed and opened (the ground truth); the
closed render is edited with the same opening and compared with the opened render over the part's region
(the pixels of the opened part in the ground truth): PSNR and SSIM, ``forward_knn`` vs ``inverse`` and
environment map on/off.

Usage::

    vusnet-bench augment [repeat=3] [train_width=1333] [fidelity=false] [models_dir=...] [parts_dir=...]
                         [poses_dir=...] [out=FILE]
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from vusnet.bench.common import median, parse_kv, print_table, write_json
from vusnet.paths import PROJECT_ROOT, SHARED_DIR

FIXTURE_PARTS = PROJECT_ROOT / "tests" / "fixtures" / "parts"

# ------------------------------------------------------------------------------ shaded source renders


def _car_paint(i: int) -> np.ndarray:
    palette = np.array([[170, 30, 30], [40, 70, 150], [200, 200, 205], [40, 40, 45], [180, 140, 40],
                        [60, 120, 80]], np.float32)
    return palette[i % len(palette)]


def render_shaded(scene, motions: dict | None = None, light=(0.35, -0.8, -0.45)) -> np.ndarray:
    """A shaded, textured render of a scene's cars over a plain road/sky background.

    The texture is a function of the *rest* (closed) model position of each surface point, so it moves with
    an opened part: ``render_shaded(scene, {i: motions})`` is the ground truth of opening car ``i``.
    Back faces (inside of the body or of an opened part) are dark interior trim.

    Args:
        scene: ``augment.edit.Scene`` (its image is ignored).
        motions: car index -> tuple of ``PartMotion`` to render opened.
    Returns:
        (H, W, 3) uint8 RGB.
    """
    from augment.edit.movable import open_vertices
    from augment.edit.scene import model_data
    from augment.camera import pose_to_rt
    from augment.raster import Raster, rasterize

    H, W = scene.size
    rows = np.linspace(0.0, 1.0, H, dtype=np.float32)[:, None]
    sky = np.array([175, 195, 215], np.float32)
    road = np.array([95, 95, 100], np.float32)
    horizon = 0.42
    t = np.clip((rows - horizon) / (1 - horizon), 0, 1)[..., None]
    bg = np.where(rows[..., None] < horizon, sky * (0.85 + 0.15 * rows[..., None] / horizon), road * (0.8 + 0.3 * t))
    img = np.broadcast_to(bg, (H, W, 3)).astype(np.float32).copy()
    raster = Raster.empty(H, W)
    rest = []
    for i, car in enumerate(scene.cars):
        data = model_data(car)
        R, tt = pose_to_rt(car.pose)
        v = data.vertices
        if motions and i in motions:
            v = open_vertices(car, data, tuple(motions[i]))
        cam = v @ R.T + tt
        rest.append((data, cam))
        rasterize(cam, data.faces, scene.K, H, W, out=raster, mesh_id=i)
    L = np.asarray(light, np.float64)
    L /= np.linalg.norm(L)
    for i, car in enumerate(scene.cars):
        m = raster.mesh_id == i
        if not m.any():
            continue
        data, cam = rest[i]
        fid = raster.face_id[m]
        b = raster.bary[m].astype(np.float64)
        tri = data.faces[fid]
        V = data.vertices  # rest positions: texture coordinates
        P = V[tri[:, 0]] * b[:, :1] + V[tri[:, 1]] * b[:, 1:2] + V[tri[:, 2]] * b[:, 2:3]
        tc = cam[tri]
        n = np.cross(tc[:, 1] - tc[:, 0], tc[:, 2] - tc[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        back = raster.backface[m]
        n[back] *= -1
        lam = np.clip(n @ L, 0, 1)
        checker = ((np.floor(P[:, 0] * 6) + np.floor(P[:, 1] * 6) + np.floor(P[:, 2] * 6)) % 2)
        stripes = 0.5 + 0.5 * np.sin(P[:, 2] * 23.0 + P[:, 1] * 11.0)
        tex = 0.78 + 0.14 * checker + 0.08 * stripes
        col = _car_paint(i)[None, :] * (0.3 + 0.7 * lam)[:, None] * tex[:, None]
        fp = data.face_part[fid]
        from augment.vocab import PART_NAMES
        for name, c in (("headlight_left", (235, 235, 225)), ("headlight_right", (235, 235, 225)),
                        ("taillight_left", (120, 15, 15)), ("taillight_right", (120, 15, 15))):
            sel = fp == PART_NAMES.index(name)
            col[sel] = np.asarray(c, np.float32) * (0.6 + 0.4 * lam[sel, None])
        col[back] = (np.array([38, 36, 34], np.float32) * (0.6 + 0.4 * lam[back, None])) * tex[back, None]
        img[m] = col
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------- real material


def load_real(models_dir: Path, parts_dir: Path, poses_dir: Path):
    """Models with part annotations ({name: (CarModel, PartAnnotation)}) and pose files ([[CarPose]])."""
    from augment.parts import load_parts
    from datamodules.apollocar3d import load_car_model, load_car_poses

    models = {}
    for p in sorted(Path(parts_dir).glob("*.json")):
        mp = Path(models_dir) / f"{p.stem}.json"
        if not mp.exists():
            continue
        m = load_car_model(mp)
        models[m.name] = (m, load_parts(p, num_faces=m.faces.shape[0]))
    poses = [load_car_poses(p) for p in sorted(Path(poses_dir).glob("*.json"))]
    if not models:
        raise SystemExit(f"no part-annotated models: {parts_dir} has no <model>.json matching {models_dir}")
    if not poses:
        raise SystemExit(f"no car_poses files in {poses_dir}")
    return models, poses


def build_scene(models: dict, cars, size: tuple[int, int]):
    """A Scene of one pose file: every car gets an annotated model (its own when we have it, else one of
    ours, chosen by car_id), Camera_5 scaled to ``size`` (W, H); image rendered by :func:`render_shaded`."""
    from augment.camera import APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, scale_intrinsics
    from augment.edit.scene import Scene, SceneCar
    from datamodules.apollo_models import APOLLO_CAR_MODELS

    names = sorted(models)
    K = scale_intrinsics(APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, size)
    scene_cars = []
    for c in cars:
        name = APOLLO_CAR_MODELS.get(c.car_id, ("", ""))[0]
        if name not in models:
            name = names[c.car_id % len(names)]
        m, parts = models[name]
        scene_cars.append(SceneCar(vertices=m.vertices, faces=m.faces, pose=np.asarray(c.pose), parts=parts,
                                   model=name, car_id=c.car_id, visible_rate=c.visible_rate, area=c.area))
    scene = Scene(image=np.zeros((size[1], size[0], 3), np.uint8), K=K, cars=scene_cars)
    scene.image = render_shaded(scene)
    return scene


# ----------------------------------------------------------------------------------------- speed


def _speed(models, pose_files, size, warp, repeat, seed=0):
    from augment.edit import STAGES, EditConfig, edit_scene

    cfg = EditConfig(p_edit=1.0, max_edits=8, warp=warp, p_lights=0.5, max_parts=2)
    per_vehicle = {s: [] for s in STAGES + ("total",)}
    n_edited = 0
    for cars in pose_files:
        scene = build_scene(models, cars, size)
        for r in range(repeat + 1):  # first pass warms caches and numba
            rng = np.random.default_rng(1000 + r)
            t0 = time.perf_counter()
            res = edit_scene(scene, rng, cfg)
            total = (time.perf_counter() - t0) * 1e3
            n = len(res.edits)
            if r == 0 or n == 0:
                continue
            for s in STAGES:
                per_vehicle[s].append(res.timings[s] / n)
            per_vehicle["total"].append(total / n)
            n_edited += n
    return {s: median(v) for s, v in per_vehicle.items()}, n_edited


# -------------------------------------------------------------------------------------- fidelity


def _psnr_ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """PSNR (dB) and SSIM (Wang et al. 2004, 7x7 Gaussian window on luminance) over ``mask``."""
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    mse = float(((a[mask] - b[mask]) ** 2).mean())
    psnr = 10 * np.log10(255.0 ** 2 / max(mse, 1e-10))
    ya = a @ np.array([0.299, 0.587, 0.114])
    yb = b @ np.array([0.299, 0.587, 0.114])
    blur = lambda x: cv2.GaussianBlur(x, (7, 7), 1.5)
    mu_a, mu_b = blur(ya), blur(yb)
    saa = blur(ya * ya) - mu_a ** 2
    sbb = blur(yb * yb) - mu_b ** 2
    sab = blur(ya * yb) - mu_a * mu_b
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    ssim = ((2 * mu_a * mu_b + c1) * (2 * sab + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (saa + sbb + c2))
    return float(psnr), float(ssim[mask].mean())


def _fidelity(models, pose_files, size, max_pairs=24, seed=0):
    from augment.edit import CarEdit, EditConfig, PartMotion, car_stats, edit_scene, render_scene
    from augment.edit.scene import PART_INDEX, model_data

    rng = np.random.default_rng(seed)
    results = {(w, e): ([], []) for w in ("forward_knn", "inverse") for e in ("envmap", "no_envmap")}
    count = 0
    for cars in pose_files:
        if count >= max_pairs:
            break
        scene = build_scene(models, cars, size)
        stats = car_stats(scene, render_scene(scene))
        for i, (car, st) in enumerate(zip(scene.cars, stats)):
            if count >= max_pairs or st.visible_pixels < 3000 or st.truncation > 0.05:
                continue
            cands = [p for p in car.parts.movable() if st.part_pixels.get(p, 0) >= 200]
            if not cands:
                continue
            part = str(rng.choice(cands))
            lo, hi = car.parts.parts[part].angle_range_deg
            angle = float(np.deg2rad(rng.uniform(lo + 0.3 * (hi - lo), lo + 0.8 * (hi - lo))))
            motion = (PartMotion(part, angle),)
            gt = render_shaded(scene, {i: motion})
            # Region: the opened part in the ground truth, where it is the nearest surface.
            from augment.edit.movable import render_opened
            op = render_opened(car, motion, scene.K, *scene.size)
            gt_state = render_scene(scene)
            region = np.zeros(scene.size, bool)
            if op is None:
                continue
            sl = op.crop.slices
            other = (gt_state.mesh_id[sl] >= 0) & (gt_state.mesh_id[sl] != i) & (gt_state.depth[sl] < op.raster.depth)
            region[sl] = op.moved & ~other
            if region.sum() < 100:
                continue
            for w in ("forward_knn", "inverse"):
                for e in ("envmap", "no_envmap"):
                    cfg = EditConfig(warp=w, envmap="image" if e == "envmap" else "none")
                    res = edit_scene(scene, np.random.default_rng(0), cfg, edits=[CarEdit(i, motion)])
                    p, s = _psnr_ssim(res.image, gt, region)
                    results[(w, e)][0].append(p)
                    results[(w, e)][1].append(s)
            count += 1
    return {w: {e: {"psnr": median(results[(w, e)][0]), "ssim": median(results[(w, e)][1])}
                for e in ("envmap", "no_envmap")} for w in ("forward_knn", "inverse")}, count


def main(argv: list[str]) -> dict:
    args = parse_kv(argv, {
        "repeat": 3, "train_width": 1333, "fidelity": False, "files": 6,
        "models_dir": str(SHARED_DIR / "apollocar3d" / "car_models_json"),
        "parts_dir": str(FIXTURE_PARTS),
        "poses_dir": str(SHARED_DIR / "apollocar3d" / "car_poses"),
        "out": "",
    })
    import numba

    numba.set_num_threads(1)
    cv2.setNumThreads(1)
    models, poses = load_real(Path(args["models_dir"]), Path(args["parts_dir"]), Path(args["poses_dir"]))
    poses = poses[: args["files"]]
    half = (1692, 1355)
    tw = args["train_width"]
    train = (tw, int(round(tw * 2710 / 3384)))
    from augment.edit import STAGES

    result = {"ms_per_vehicle": {}, "resolution": {"half": list(half), "train": list(train)},
              "models": sorted(models), "pose_files": len(poses)}
    rows = []
    for res_name, size in (("half", half), ("train", train)):
        for warp in ("inverse", "forward_knn"):
            med, n = _speed(models, poses, size, warp, args["repeat"])
            key = warp if res_name == "half" else f"{warp}@train"
            result["ms_per_vehicle"][key] = med
            result["ms_per_vehicle"][key]["vehicles"] = n
            rows.append([f"{size[0]}x{size[1]}", warp, n] + [med[s] for s in STAGES + ("total",)])
    print("median ms per edited vehicle (one core)")
    print_table(["resolution", "warp", "vehicles", *STAGES, "total"], rows)
    if args["fidelity"]:
        fid, count = _fidelity(models, poses, half)
        result["fidelity"] = fid
        result["fidelity"]["count"] = count
        print(f"\nfidelity over the opened part's region ({count} pairs, median)")
        print_table(["warp", "envmap", "PSNR dB", "SSIM"],
                    [[w, e, fid[w][e]["psnr"], fid[w][e]["ssim"]] for w in ("forward_knn", "inverse")
                     for e in ("envmap", "no_envmap")])
    write_json(result, "augment", args["out"] or None)
    return result
