"""``vusnet-bench raster``: speed and accuracy of augment.raster on real ApolloCar3D cars at real poses.

Speed: median ms for one car at full (3384x2710) and half resolution, into a fresh buffer and into a
reused one, against the vectorised numpy z-buffer on the same mesh in the same run.
Accuracy: against brute-force ray casting on small images focused on each car (depth within 1e-4
relative, coverage mismatch).

Options: ``models_dir=`` ``poses_dir=`` (default ../shared/apollocar3d), ``repeat=``, ``out=FILE``,
``accuracy=true|false``, ``threads=1`` (numba threads; the rasteriser is single-threaded anyway).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from augment import camera as cam
from augment.raster import Raster, rasterize
from datamodules.apollo_models import APOLLO_CAR_MODELS
from datamodules.apollocar3d import load_car_model, load_car_poses
from vusnet.bench.common import median, parse_kv, print_table, time_ms, write_json
from vusnet.bench.numpy_zbuffer import numpy_zbuffer
from vusnet.bench.raycast_reference import raycast
from vusnet.paths import SHARED_DIR


def real_instances(models_dir: Path, poses_dir: Path) -> list[tuple]:
    """[(CarModel, pose (6,))]: for each model, the nearest real pose of that car id, else any real pose."""
    name_to_id = {name: i for i, (name, _) in APOLLO_CAR_MODELS.items()}
    models = [load_car_model(p) for p in sorted(models_dir.glob("*.json"))]
    if not models:
        raise SystemExit(f"{models_dir}: no car model JSON files")
    poses = [c for p in sorted(poses_dir.glob("*.json")) for c in load_car_poses(p)]
    if not poses:
        raise SystemExit(f"{poses_dir}: no car_poses files")
    out = []
    for i, m in enumerate(models):
        own = [c for c in poses if c.car_id == name_to_id.get(m.name)]
        pick = min(own, key=lambda c: c.pose[5]) if own else poses[(7 * i) % len(poses)]
        out.append((m, pick.pose))
    return out


def focus_intrinsics(vertices_cam: np.ndarray, size: tuple[int, int], margin: float = 0.1) -> np.ndarray:
    """K of a crop of the full Camera_5 image around the car, scaled to ``size`` (keeps its real perspective)."""
    uv, _ = cam.project(vertices_cam, cam.APOLLO_CAMERA_5)
    lo, hi = np.nanmin(uv, 0), np.nanmax(uv, 0)
    span = (hi - lo) * (1 + 2 * margin)
    s = min(size[0] / span[0], size[1] / span[1])
    K = cam.APOLLO_CAMERA_5.copy()
    K[:2] *= s
    centre = (lo + hi) / 2 * s
    K[0, 2] += size[0] / 2 - centre[0]
    K[1, 2] += size[1] / 2 - centre[1]
    return K


def accuracy(instances, size=(160, 128)) -> list[dict]:
    rows = []
    W, H = size
    for model, pose in instances:
        X = cam.model_to_camera(model.vertices, pose)
        K = focus_intrinsics(X, size)
        r = rasterize(X, model.faces, K, H, W)
        ref_depth, ref_face = raycast(X, model.faces, K, H, W)
        cov, ref_cov = r.face_id >= 0, ref_face >= 0
        both = cov & ref_cov
        rel = np.abs(r.depth[both] - ref_depth[both]) / ref_depth[both]
        rows.append(
            {
                "model": model.name,
                "pixels": int(ref_cov.sum()),
                "coverage_mismatch": float(np.mean(cov != ref_cov)),
                "depth_ok_fraction": float(np.mean(rel <= 1e-4)),
                "face_id_agree": float(np.mean(r.face_id[both] == ref_face[both])),
            }
        )
    return rows


def speed(X: np.ndarray, faces: np.ndarray, K: np.ndarray, size: tuple[int, int], repeat: int) -> dict:
    """Median ms of one rasterisation of ``(X, faces)`` at ``size`` (W, H): fresh buffer, reused buffer, numpy."""
    W, H = size
    fresh = time_ms(lambda: rasterize(X, faces, K, H, W), repeat)
    buf = Raster.empty(H, W)

    def into_buffer():
        buf.depth.fill(np.inf)
        buf.face_id.fill(-1)
        buf.mesh_id.fill(-1)
        rasterize(X, faces, K, H, W, out=buf)

    reused = time_ms(into_buffer, repeat)
    np_ms = time_ms(lambda: numpy_zbuffer(X, faces, K, H, W), max(3, repeat // 3))
    return {
        "width": W,
        "height": H,
        "covered_pixels": int((buf.face_id >= 0).sum()),
        "numba_ms": median(fresh),
        "numba_reused_buffer_ms": median(reused),
        "numpy_ms": median(np_ms),
        "speedup_vs_numpy": median(np_ms) / median(fresh),
    }


def main(argv: list[str]) -> dict:
    opts = parse_kv(
        argv,
        {
            "models_dir": str(SHARED_DIR / "apollocar3d" / "car_models_json"),
            "poses_dir": str(SHARED_DIR / "apollocar3d" / "car_poses"),
            "repeat": 15,
            "out": "",
            "accuracy": True,
            "threads": 1,
        },
    )
    import numba

    numba.set_num_threads(max(1, min(opts["threads"], numba.config.NUMBA_NUM_THREADS)))
    instances = real_instances(Path(opts["models_dir"]), Path(opts["poses_dir"]))
    # Speed on the nearest real car at its own real pose (the largest on screen: the costly case).
    model, pose = min(instances, key=lambda mp: mp[1][5])
    X = cam.model_to_camera(model.vertices, pose)
    result: dict = {"model": model.name, "faces": int(len(model.faces)), "pose": [float(x) for x in pose], "speed": {}}
    rows = []
    full = cam.APOLLO_IMAGE_SIZE
    for label, size in (("full", full), ("half", (full[0] // 2, full[1] // 2))):
        W, H = size
        K = cam.scale_intrinsics(cam.APOLLO_CAMERA_5, full, size)
        entry = speed(X, model.faces, K, size, opts["repeat"])
        covered = entry["covered_pixels"]
        result["speed"][label] = entry
        rows.append(
            [
                label,
                f"{W}x{H}",
                covered,
                entry["numba_ms"],
                entry["numba_reused_buffer_ms"],
                entry["numpy_ms"],
                entry["speedup_vs_numpy"],
            ]
        )
    print(f"rasterise {model.name} ({len(model.faces)} faces) at a real pose, median of {opts['repeat']}")
    print_table(["res", "size", "covered px", "numba ms", "numba reused-buf ms", "numpy ms", "x numpy"], rows)
    if opts["accuracy"]:
        acc = accuracy(instances)
        result["accuracy"] = acc
        print("\naccuracy vs brute-force ray casting (160x128, focused on the car)")
        print_table(
            ["model", "covered px", "coverage mismatch", "depth ok (1e-4 rel)", "same face"],
            [
                [
                    a["model"],
                    a["pixels"],
                    f"{a['coverage_mismatch']:.5f}",
                    f"{a['depth_ok_fraction']:.5f}",
                    f"{a['face_id_agree']:.4f}",
                ]
                for a in acc
            ],
        )
    write_json(result, "raster", opts["out"] or None)
    return result
