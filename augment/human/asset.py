"""Export the ``anny`` body model to a compact ``.npz`` asset skinned in numpy at sample time.

``anny`` (PyPI; Apache-2.0 code, CC0 MakeHuman assets) needs torch, warp-lang and a ~790 MB cache that
takes ~90 s to build the first time a process constructs it. The per-sample path (``augment.human.body``)
reads only the file this module writes, so neither anny nor warp-lang is imported there.

Build it once (the install step or the first test session does)::

    python -m augment.human.asset build                  # -> outputs/cache/human/anny_body.npz
    python -m augment.human.asset build out=/some/file.npz samples=64 components=10
    python -m augment.human.asset build force=true       # rebuild even when current
    python -m augment.human.asset build source=smplx model_path=/path/SMPLX_NEUTRAL.npz  # see smplx_adapter

``build`` returns at once when the file exists and is current (same asset version, anny version and
build options, recorded in the file); otherwise it exports again (~90 s the first time, ~10 s with anny's
cache in place).

``ANNY_CACHE_DIR`` defaults to ``outputs/cache/anny`` here so anny's cache stays inside the project's
output tree. The upstream licence notices are copied next to the asset (``<asset>.licenses/``).

What the asset holds (body frame: x = the body's left, y = up, z = forward, metres; the same axes as SMPL):

* ``rest_vertices`` (V, 3) float32: mean rest shape (MakeHuman's A-pose); ``faces`` (F, 3) int32.
* ``shape_basis`` (S, V + J, 3) float32: principal components of the rest vertices *and* bone heads over
  ``samples`` adult phenotypes (gender, age, muscle, weight, height, proportions drawn uniformly from
  adult ranges), scaled by their standard deviation so that coefficients ~ N(0, 1) stay realistic.
* ``bone_heads`` (J, 3) float32 rest joint positions; ``bone_parents`` (J,) int16 (-1 for the root);
  ``bone_labels`` (J,) str.
* ``skin_indices`` / ``skin_weights`` (V, k) int16 / float32: the ``k`` largest linear-blend-skinning
  weights per vertex, renormalised to sum to 1.
* ``uv`` (T, 2) float32 and ``face_uv`` (F, 3) int32: texture coordinates per face corner (v up).
* ``keypoint_ptr`` (18,), ``keypoint_index`` (N,), ``keypoint_weight`` (N,): the COCO-17 regressor of
  ``anny.KeypointsRegressor.coco`` (its first 17 keypoints are COCO order), sparse rows over vertices.
* ``vertex_region`` (V,) uint8 (:data:`REGIONS`) and ``uv_region`` (R, R) uint8: body regions used by the
  procedural texture (skin, hair, upper/lower clothing, shoes, eyes), on vertices and on the UV atlas.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from augment.io import atomic_open, copy_file
from augment.paths import cache_dir

#: Body regions of ``vertex_region`` / ``uv_region`` (index = value).
REGIONS: tuple[str, ...] = ("skin", "hair", "upper", "lower", "shoes", "eyes")
REGION_INDEX = {name: i for i, name in enumerate(REGIONS)}
ASSET_VERSION = 1
ASSET_NAME = "anny_body.npz"
#: Body sources and the default asset file of each (``VUSNET_HUMAN_BODY`` selects one).
BODY_ASSETS = {"anny": ASSET_NAME, "smplx": "smplx_body.npz"}
UV_ATLAS_SIZE = 512
LICENSE_DIR = Path(__file__).resolve().parent / "licenses"

# anny's frame (x left, y backwards, z up; Blender convention) -> body frame (x left, y up, z forward).
_ANNY_TO_BODY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

#: Adult phenotype ranges sampled for the shape basis (anny's "age" 2/3 is "young", 1.0 "old").
PHENOTYPE_RANGES = {
    "gender": (0.0, 1.0),
    "age": (0.67, 0.95),
    "muscle": (0.2, 0.8),
    "weight": (0.2, 0.85),
    "height": (0.3, 0.6),
    "proportions": (0.3, 0.7),
}


def default_asset_path(source: str | None = None) -> Path:
    """``$VUSNET_HUMAN_ASSET``, else ``<outputs>/cache/human/<file of source>`` (:data:`BODY_ASSETS`).

    ``source`` defaults to ``$VUSNET_HUMAN_BODY`` or ``anny``; ``smplx`` is the asset converted by
    ``augment.human.smplx_adapter``.
    """
    env = os.environ.get("VUSNET_HUMAN_ASSET")
    if env:
        return Path(env)
    source = source or os.environ.get("VUSNET_HUMAN_BODY") or "anny"
    if source not in BODY_ASSETS:
        raise ValueError(f"body source {source!r} (VUSNET_HUMAN_BODY) unknown; expected one of {list(BODY_ASSETS)}")
    return cache_dir("human") / BODY_ASSETS[source]


def _import_anny():
    os.environ.setdefault("ANNY_CACHE_DIR", str(cache_dir("anny")))
    try:
        import anny  # noqa: F401
        import torch  # noqa: F401
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "building the human body asset needs the 'anny' package (pip install anny; Apache-2.0 code, "
            f"CC0 MakeHuman assets): {e}"
        ) from e
    import anny

    return anny


def _regions(
    rest: np.ndarray, labels: list[str], skin_idx: np.ndarray, skin_w: np.ndarray, heads: np.ndarray
) -> np.ndarray:
    """(V,) uint8 region per vertex from its dominant bone and its height (body frame)."""
    dominant = np.array(labels, dtype=object)[skin_idx[np.arange(len(skin_idx)), np.argmax(skin_w, axis=1)]]
    region = np.full(len(rest), REGION_INDEX["upper"], dtype=np.uint8)
    head_i = labels.index("head")
    eye_y = heads[labels.index("eye.L"), 1]
    for v, name in enumerate(dominant):
        if name.startswith(("upperleg", "lowerleg", "pelvis")):
            region[v] = REGION_INDEX["lower"]
        elif name.startswith(("foot", "toe")):
            region[v] = REGION_INDEX["shoes"]
        elif name.startswith(("wrist", "finger", "metacarpal")):
            region[v] = REGION_INDEX["skin"]
        elif name.startswith("eye"):
            region[v] = REGION_INDEX["eyes"]
        elif name.startswith(("head", "neck", "jaw")):
            region[v] = REGION_INDEX["skin"]
    # Waist: torso vertices below the hip joints' height + 8 cm wear the lower garment.
    hip_y = heads[labels.index("upperleg01.L"), 1]
    torso = region == REGION_INDEX["upper"]
    region[torso & (rest[:, 1] < hip_y + 0.08)] = REGION_INDEX["lower"]
    # Hair: head vertices above the brow, and behind the ears down to the nape.
    head_c = heads[head_i]
    on_head = (dominant == "head") | np.char.startswith(dominant.astype(str), "neck")
    scalp = on_head & ((rest[:, 1] > eye_y + 0.035) | ((rest[:, 2] < head_c[2] - 0.02) & (rest[:, 1] > eye_y - 0.07)))
    region[scalp & (region == REGION_INDEX["skin"])] = REGION_INDEX["hair"]
    return region


def _uv_region_atlas(uv: np.ndarray, face_uv: np.ndarray, face_region: np.ndarray, size: int) -> np.ndarray:
    """(size, size) uint8 region per texel: rasterise the UV triangles (row 0 = v 1)."""
    from augment.raster import rasterize

    pts = np.column_stack([uv[:, 0] * size - 0.5, (1.0 - uv[:, 1]) * size - 0.5, np.ones(len(uv))])
    r = rasterize(pts, face_uv, np.eye(3), size, size, near=1e-3)
    atlas = np.full((size, size), REGION_INDEX["upper"], dtype=np.uint8)
    covered = r.face_id >= 0
    atlas[covered] = face_region[r.face_id[covered]]
    # Dilate labels into the gaps between UV islands so bilinear/nearest lookups at seams stay in-region.
    import cv2

    filled = covered.copy()
    for _ in range(4):
        grown = cv2.dilate(atlas, np.ones((3, 3), np.uint8))
        new = cv2.dilate(filled.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~filled
        atlas[new] = grown[new]
        filled |= new
    return atlas


def _build_key(samples: int, components: int, top_k: int, seed: int) -> str:
    """What a built asset depends on besides anny's version (recorded in the file as ``build_key``)."""
    return f"v{ASSET_VERSION} samples={samples} components={components} top_k={top_k} seed={seed}"


def asset_is_current(path: str | Path, samples: int = 48, components: int = 8, top_k: int = 6, seed: int = 0) -> bool:
    """True when ``path`` holds an asset of this version built with these options and the installed anny
    (or, without anny installed, any anny: the file is all the per-sample path needs)."""
    p = Path(path)
    if not p.is_file():
        return False
    try:
        with np.load(p, allow_pickle=False) as z:
            key = str(z["build_key"]) if "build_key" in z.files else ""
            source = str(z["source"]) if "source" in z.files else ""
    except (OSError, ValueError):
        return False
    if key != _build_key(samples, components, top_k, seed):
        return False
    try:
        from importlib.metadata import PackageNotFoundError, version

        return source == f"anny {version('anny')}"
    except PackageNotFoundError:
        return True


def build_asset(
    out: str | Path | None = None,
    samples: int = 48,
    components: int = 8,
    top_k: int = 6,
    seed: int = 0,
    verbose: bool = True,
) -> Path:
    """Export anny to ``out`` (default :func:`default_asset_path`) and return the path.

    Args:
        samples: number of adult phenotypes for the shape basis.
        components: number of shape components kept.
        top_k: skinning weights kept per vertex (anny stores 9; 6 keep > 99% of the mass).
        seed: seed of the phenotype sampling.
    """
    t0 = time.perf_counter()
    anny = _import_anny()
    import torch

    out = Path(out) if out else default_asset_path()
    model = anny.Anny()
    labels = list(model.bone_labels)
    parents = np.asarray(model.bone_parents, dtype=np.int16)
    rng = np.random.default_rng(seed)
    names = list(model.phenotype_labels)
    missing = [k for k in PHENOTYPE_RANGES if k not in names]
    if missing:
        raise RuntimeError(f"anny {anny.__version__}: phenotype labels {names} lack {missing}")
    phen = {k: torch.as_tensor(rng.uniform(*PHENOTYPE_RANGES[k], samples), dtype=torch.float64) for k in names}
    with torch.no_grad():
        rest = model(phenotype_kwargs=phen)
        verts = rest["rest_vertices"].double().numpy() @ _ANNY_TO_BODY.T  # (N, V, 3)
        heads = rest["rest_bone_heads"].double().numpy() @ _ANNY_TO_BODY.T  # (N, J, 3)
        regressor = anny.KeypointsRegressor.coco(model)
        kp_w = regressor.regression_weights.double().numpy()[:17]

    V, J = verts.shape[1], heads.shape[1]
    stature = verts[:, :, 1].max(1) - verts[:, :, 1].min(1)
    stacked = np.concatenate([verts, heads], axis=1).reshape(samples, -1)
    mean = stacked.mean(0)
    _, s, vt = np.linalg.svd(stacked - mean, full_matrices=False)
    std = s[:components] / np.sqrt(max(samples - 1, 1))
    basis = (vt[:components] * std[:, None]).reshape(components, V + J, 3)
    explained = float((s[:components] ** 2).sum() / (s**2).sum())
    mean = mean.reshape(V + J, 3)

    w_all = model.vertex_bone_weights.double().numpy()
    i_all = model.vertex_bone_indices.long().numpy()
    order = np.argsort(-w_all, axis=1)[:, :top_k]
    skin_w = np.take_along_axis(w_all, order, axis=1)
    skin_i = np.take_along_axis(i_all, order, axis=1)
    kept = skin_w.sum(1)
    skin_w = skin_w / kept[:, None]

    faces = model.faces.long().numpy().astype(np.int32)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise RuntimeError(f"anny {anny.__version__}: expected triangle faces, got shape {faces.shape}")
    uv = model.texture_coordinates.double().numpy().astype(np.float32)
    face_uv = model.face_texture_coordinate_indices.long().numpy().astype(np.int32)

    rows = [np.nonzero(kp_w[k] > 1e-7)[0] for k in range(17)]
    ptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int32)
    kp_index = np.concatenate(rows).astype(np.int32)
    kp_weight = np.concatenate([kp_w[k, r] / kp_w[k, r].sum() for k, r in enumerate(rows)]).astype(np.float32)

    vertex_region = _regions(mean[:V], labels, skin_i, skin_w, mean[V:])
    face_region = np.array(
        [np.bincount(vertex_region[f], minlength=len(REGIONS)).argmax() for f in faces], dtype=np.uint8
    )
    uv_region = _uv_region_atlas(uv, face_uv, face_region, UV_ATLAS_SIZE)

    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(out, "wb") as fh:
        np.savez_compressed(
            fh,
            version=np.int32(ASSET_VERSION),
            source=np.str_(f"anny {anny.__version__}"),
            rest_vertices=mean[:V].astype(np.float32),
            bone_heads=mean[V:].astype(np.float32),
            shape_basis=basis.astype(np.float32),
            shape_std=std.astype(np.float32),
            bone_parents=parents,
            bone_labels=np.array(labels),
            faces=faces,
            uv=uv,
            face_uv=face_uv,
            skin_indices=skin_i.astype(np.int16),
            skin_weights=skin_w.astype(np.float32),
            keypoint_ptr=ptr,
            keypoint_index=kp_index,
            keypoint_weight=kp_weight,
            keypoint_labels=np.array(regressor.labels[:17]),
            vertex_region=vertex_region,
            uv_region=uv_region,
            build_key=np.str_(_build_key(samples, components, top_k, seed)),
        )
    lic = out.with_name(out.name + ".licenses")
    lic.mkdir(exist_ok=True)
    for f in LICENSE_DIR.iterdir():
        copy_file(f, lic / f.name)
    if verbose:
        print(
            f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) in {time.perf_counter() - t0:.1f} s: "
            f"V={V} F={len(faces)} J={J}, {components} shape components explain {explained:.1%}, "
            f"top-{top_k} skinning keeps >= {kept.min():.3f} of the weight; stature {stature.min():.2f}-"
            f"{stature.max():.2f} m (mean {stature.mean():.2f})"
        )
    return out


def ensure_asset(path: str | Path | None = None) -> Path:
    """The asset path, building it first (needs anny) when it does not exist yet."""
    p = Path(path) if path else default_asset_path()
    if not p.exists():
        if p.name == BODY_ASSETS["smplx"] or (not path and os.environ.get("VUSNET_HUMAN_BODY") == "smplx"):
            raise FileNotFoundError(
                f"{p}: SMPL-X body asset missing; convert the SMPL-X model first with "
                "'python -m augment.human.asset build source=smplx model_path=SMPLX_NEUTRAL.npz'"
            )
        build_asset(p)
    return p


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] != "build":
        raise SystemExit(
            "usage: python -m augment.human.asset build [out=FILE] [samples=48] [components=8] "
            "[top_k=6] [seed=0] [force=false]\n"
            "       python -m augment.human.asset build source=smplx model_path=SMPLX_NEUTRAL.npz "
            "[out=FILE] [components=10] [top_k=4] [force=false]"
        )
    opts: dict[str, str] = {}
    for a in argv[1:]:
        if "=" not in a:
            raise SystemExit(f"expected key=value, got {a!r}")
        k, v = a.split("=", 1)
        opts[k] = v
    source = opts.pop("source", "anny")
    if source == "smplx":
        from augment.human.smplx_adapter import build_from_options

        build_from_options(opts)
        return
    if source != "anny":
        raise SystemExit(f"unknown source {source!r}; expected anny or smplx")
    for k in opts:
        if k not in ("out", "samples", "components", "top_k", "seed", "force"):
            raise SystemExit(f"unknown option {k!r}; options: source, out, samples, components, top_k, seed, force")
    kw = dict(
        samples=int(opts.get("samples", 48)),
        components=int(opts.get("components", 8)),
        top_k=int(opts.get("top_k", 6)),
        seed=int(opts.get("seed", 0)),
    )
    out = Path(opts["out"]) if opts.get("out") else default_asset_path("anny")
    force = opts.get("force", "false").lower() in ("1", "true", "yes")
    if not force and asset_is_current(out, **kw):
        print(f"{out} is current ({_build_key(**kw)}); nothing to do (force=true rebuilds)")
        return
    build_asset(out, **kw)


if __name__ == "__main__":
    main()
