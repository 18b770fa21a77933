"""Real car models at real poses as edit scenes, shaded over a plain road/sky background.

ApolloCar3D images are not shipped, so the benchmarks (``vusnet-bench augment|train``), the augmentation
preview (``vusnet-augment``) and tests build their source images from the car models and car_poses files:
:func:`load_real` reads them, :func:`build_scene` poses one pose file's cars into an ``augment.edit.Scene``
and :func:`render_shaded` renders it (opened parts included, as ground truth for the edit's fidelity).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


def _car_paint(i: int) -> np.ndarray:
    palette = np.array(
        [[170, 30, 30], [40, 70, 150], [200, 200, 205], [40, 40, 45], [180, 140, 40], [60, 120, 80]], np.float32
    )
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
    from augment.camera import pose_to_rt
    from augment.edit.movable import open_vertices
    from augment.edit.scene import model_data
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
    for i in range(len(scene.cars)):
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
        checker = (np.floor(P[:, 0] * 6) + np.floor(P[:, 1] * 6) + np.floor(P[:, 2] * 6)) % 2
        stripes = 0.5 + 0.5 * np.sin(P[:, 2] * 23.0 + P[:, 1] * 11.0)
        tex = 0.78 + 0.14 * checker + 0.08 * stripes
        col = _car_paint(i)[None, :] * (0.3 + 0.7 * lam)[:, None] * tex[:, None]
        fp = data.face_part[fid]
        from augment.vocab import PART_NAMES

        for name, c in (
            ("headlight_left", (235, 235, 225)),
            ("headlight_right", (235, 235, 225)),
            ("taillight_left", (120, 15, 15)),
            ("taillight_right", (120, 15, 15)),
        ):
            sel = fp == PART_NAMES.index(name)
            col[sel] = np.asarray(c, np.float32) * (0.6 + 0.4 * lam[sel, None])
        col[back] = (np.array([38, 36, 34], np.float32) * (0.6 + 0.4 * lam[back, None])) * tex[back, None]
        img[m] = col
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def load_real(models_dir: Path, parts_dir: Path | str | None, poses_dir: Path):
    """Models with part annotations ({name: (CarModel, PartAnnotation)}) and pose files ([[CarPose]]).

    ``parts_dir``: ``vusnet-parts/1`` files ``<model>.json``; ``None`` or ``"auto"``: every model of
    ``models_dir`` annotated automatically (``augment.annotate``, about 0.3 s per model); a model that
    fails the annotator's checks is left out, with a warning naming it and the reason.
    """
    from augment.parts import load_parts
    from datamodules.apollocar3d import load_car_model, load_car_poses

    models = {}
    if parts_dir is None or str(parts_dir) == "auto":
        from augment.annotate import annotate_checked

        for mp in sorted(Path(models_dir).glob("*.json")):
            m = load_car_model(mp)
            outcome = annotate_checked(m.vertices, m.faces, m.name, m.car_type)
            if outcome.ok:
                models[m.name] = (m, outcome.annotation)
            else:
                log.warning("%s: left out of the automatically annotated models (%s)", mp, outcome.reason)
        parts_dir = f"automatic annotations of {models_dir}"
    else:
        for p in sorted(Path(parts_dir).glob("*.json")):
            mp = Path(models_dir) / f"{p.stem}.json"
            if not mp.exists():
                continue
            m = load_car_model(mp)
            models[m.name] = (m, load_parts(p, num_faces=m.faces.shape[0]))
    poses = [load_car_poses(p) for p in sorted(Path(poses_dir).glob("*.json"))]
    if not models:
        raise FileNotFoundError(f"no part-annotated models: {parts_dir} has no <model>.json matching {models_dir}")
    if not poses:
        raise FileNotFoundError(f"no car_poses files in {poses_dir}")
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
        scene_cars.append(
            SceneCar(
                vertices=m.vertices,
                faces=m.faces,
                pose=np.asarray(c.pose),
                parts=parts,
                model=name,
                car_id=c.car_id,
                visible_rate=c.visible_rate,
                area=c.area,
            )
        )
    scene = Scene(image=np.zeros((size[1], size[0], 3), np.uint8), K=K, cars=scene_cars)
    scene.image = render_shaded(scene)
    return scene
