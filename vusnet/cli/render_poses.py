"""``vusnet-render-poses``: draw real ApolloCar3D poses as shaded depth over a gray canvas.

A visual check of the camera convention: cars must stand upright on the road, seen from behind or
ahead as their pose says. Cars whose model is not in ``models_dir`` are drawn with a stand-in model of
the same type (outlined in the legend as "stand-in").

    vusnet-render-poses [models_dir=DIR] [poses_dir=DIR] [out=outputs/poses_preview.png] [num=6] [width=846]

A Hydra app (conf/render_poses.yaml): the options are config keys, ``hydra.run.dir=...`` and ``-m`` work.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import hydra
import numpy as np
from omegaconf import DictConfig

from augment import camera as cam
from augment.io import write_image
from augment.raster import Raster, rasterize
from datamodules.apollo_models import APOLLO_CAR_MODELS
from datamodules.apollocar3d import load_car_model, load_car_poses
from vusnet.paths import CONF_DIR


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) unit normals ``(v1 - v0) x (v2 - v0)`` of a mesh."""
    v = vertices[faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def shade_depth(raster: Raster, normals_per_mesh: list[np.ndarray]) -> np.ndarray:
    """(H, W, 3) uint8: Lambert-shaded surfaces tinted by depth over a gray canvas."""
    H, W = raster.shape
    img = np.full((H, W, 3), 128, dtype=np.float32)
    cov = raster.face_id >= 0
    if not cov.any():
        return img.astype(np.uint8)
    light = np.array([0.3, -0.8, -0.5])
    light /= np.linalg.norm(light)
    shade = np.zeros(cov.sum(), dtype=np.float32)
    mids, fids = raster.mesh_id[cov], raster.face_id[cov]
    for k, normals in enumerate(normals_per_mesh):
        sel = mids == k
        n = normals[fids[sel]]
        shade[sel] = np.abs(n @ light)  # meshes are single-surface with mixed winding: two-sided
    d = raster.depth[cov]
    near_far = (d - d.min()) / max(float(d.max() - d.min()), 1e-6)
    base = np.stack([230 - 120 * near_far, 200 - 60 * near_far, 120 + 100 * near_far], axis=1)
    img[cov] = base * (0.35 + 0.65 * shade[:, None])
    return np.clip(img, 0, 255).astype(np.uint8)


def render_pose_file(pose_path: Path, models: dict[int, object], by_type: dict[str, object], size: tuple[int, int]):
    W, H = size
    K = cam.scale_intrinsics(cam.APOLLO_CAMERA_5, cam.APOLLO_IMAGE_SIZE, size)
    cars = load_car_poses(pose_path)
    raster = Raster.empty(H, W)
    normals, labels = [], []
    for k, c in enumerate(cars):
        model = models.get(c.car_id)
        stand_in = model is None
        if stand_in:
            car_type = APOLLO_CAR_MODELS.get(c.car_id, ("", "2x"))[1]
            model = by_type.get(car_type) or next(iter(models.values()))
        X = cam.model_to_camera(model.vertices, c.pose)
        rasterize(X, model.faces, K, H, W, out=raster, mesh_id=k)
        normals.append(face_normals(X, model.faces))
        uv, z = cam.project(c.pose[None, 3:6], K)
        labels.append((uv[0], f"{c.car_id}{'*' if stand_in else ''} z={c.pose[5]:.0f}m"))
    img = shade_depth(raster, normals)
    for uv, text in labels:
        if np.all(np.isfinite(uv)) and 0 <= uv[0] < W and 0 <= uv[1] < H:
            cv2.putText(
                img, text, (int(uv[0]) - 30, int(uv[1])), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA
            )
    cv2.putText(img, pose_path.stem, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def render_poses(
    models_dir: str | Path, poses_dir: str | Path, out: str | Path, num: int = 6, width: int = 846
) -> Path:
    """A sheet of the first ``num`` pose files of ``poses_dir``, tiles ``width`` pixels wide; returns ``out``."""
    models_dir, poses_dir = Path(models_dir), Path(poses_dir)
    if not models_dir.is_dir() or not poses_dir.is_dir():
        raise SystemExit(
            f"need ApolloCar3D car models and car_poses: {models_dir} / {poses_dir} not found "
            "(set models_dir=... poses_dir=...)"
        )
    name_to_id = {name: i for i, (name, _) in APOLLO_CAR_MODELS.items()}
    models, by_type = {}, {}
    for p in sorted(models_dir.glob("*.json")):
        m = load_car_model(p)
        models[name_to_id.get(m.name, -1 - len(models))] = m
        by_type.setdefault(m.car_type, m)
    width = int(width)
    size = (width, int(round(width * cam.APOLLO_IMAGE_SIZE[1] / cam.APOLLO_IMAGE_SIZE[0])))
    files = sorted(poses_dir.glob("*.json"))[: int(num)]
    if not models or not files:
        raise SystemExit(f"need car model JSON files in {models_dir} and car_poses JSON files in {poses_dir}")
    tiles = [render_pose_file(p, models, by_type, size) for p in files]
    while len(tiles) % 2:
        tiles.append(np.full_like(tiles[0], 128))
    sheet = np.concatenate([np.concatenate(tiles[i : i + 2], axis=1) for i in range(0, len(tiles), 2)], axis=0)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_image(out, sheet)
    print(f"wrote {out} ({len(files)} real pose files; * = stand-in model of the same type)")
    return out


@hydra.main(config_path=str(CONF_DIR), config_name="render_poses", version_base="1.3")
def main(cfg: DictConfig) -> None:
    render_poses(cfg.models_dir, cfg.poses_dir, cfg.out, cfg.num, cfg.width)


if __name__ == "__main__":
    main()
