"""Convert an SMPL-X model file into the body asset :class:`augment.human.body.BodyModel` reads.

The SMPL-X model files (``SMPLX_NEUTRAL.npz`` / ``.pkl`` / ``_MALE`` / ``_FEMALE``, from the SMPL-X site
under its own non-commercial licence, which the converted asset inherits) are read with numpy only; the
``smplx`` package is not needed. Build the asset once::

    python -m augment.human.asset build source=smplx model_path=/path/SMPLX_NEUTRAL.npz
    python -m augment.human.asset build source=smplx model_path=... out=/some/file.npz components=10 top_k=4

and select it for augmentation with ``VUSNET_HUMAN_BODY=smplx`` (the default file
``<outputs>/cache/human/smplx_body.npz``) or ``VUSNET_HUMAN_ASSET=/some/file.npz`` (any file); see
:func:`augment.human.asset.default_asset_path`. ``HumanConfig.asset`` points one synthesis at a file.

What is read: ``v_template`` (V, 3), ``f`` (F, 3), ``shapedirs`` (V, 3, B), ``J_regressor`` (55, V),
``kintree_table`` (2, 55), ``weights`` (V, 55); ``vt`` (T, 2) / ``ft`` (F, 3) when present. Pose-dependent
correctives (``posedirs``), expressions and hand PCA are not used: the body is skinned by plain LBS.

Bones. SMPL-X's axes are the body frame's (x = the body's left, y = up, z = forward, metres) and its joints
are renamed to the bone labels the motions and placement use (:data:`SMPLX_TO_BONE`): SMPL-X's spine1/2/3
become ``spine04``/``spine03``/``spine01``, as in :data:`augment.human.motion.SMPL_TO_BODY`, so imported
SMPL poses drive the same joints. The anny bones SMPL-X has no joint for (:data:`BONES_NOT_IN_SMPLX`:
``spine05``/``spine02``, the arm twist bones ``upperarm02``/``lowerarm02``, ``shoulder01``, ``pelvis.*``,
``neck02/03``, metacarpals, individual toes) are absent from the asset; the motion code spreads the torso
bend over the spine bones present and skips absent twist bones. SMPL-X rests in a T-pose (anny in an A-pose);
motions set segment directions, so either rest pose works.

COCO-17 keypoints: nose, eyes and ears are the standard SMPL-X vertices (:data:`SMPLX_FACE_VERTICES`, as
in the ``smplx`` package's ``vertex_ids``); shoulders, elbows, wrists, hips, knees and ankles are the rows
of ``J_regressor`` of the matching joints, all as sparse rows over vertices.

UVs: SMPL-X's ``vt``/``ft`` when the file has them, else a per-region cylindrical fallback
(:func:`region_cylinder_uv`): every body region gets its own horizontal band of the atlas, so the region
atlas is exact even though the charts within a band overlap.
"""

from __future__ import annotations

import hashlib
import pickle
import time
from pathlib import Path

import numpy as np

from augment.human.asset import (
    ASSET_VERSION,
    BODY_ASSETS,
    REGIONS,
    UV_ATLAS_SIZE,
    _regions,
    _uv_region_atlas,
    default_asset_path,
)
from augment.io import atomic_open

#: SMPL-X's 55 joints in the model's order (the ``smplx`` package's ``JOINT_NAMES[:55]``).
SMPLX_JOINTS: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "jaw",
    "left_eye_smplhf",
    "right_eye_smplhf",
    *(
        f"{s}_{f}{k}"
        for s in ("left", "right")
        for f in ("index", "middle", "pinky", "ring", "thumb")
        for k in (1, 2, 3)
    ),
)
#: SMPL-X's kinematic tree (parent of each joint; -1 for the pelvis), checked against the file's.
SMPLX_PARENTS: tuple[int, ...] = (
    -1,
    0,
    0,
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    7,
    8,
    9,
    9,
    9,
    12,
    13,
    14,
    16,
    17,
    18,
    19,
    15,
    15,
    15,
    20,
    25,
    26,
    20,
    28,
    29,
    20,
    31,
    32,
    20,
    34,
    35,
    20,
    37,
    38,
    21,
    40,
    41,
    21,
    43,
    44,
    21,
    46,
    47,
    21,
    49,
    50,
    21,
    52,
    53,
)

_FINGER = {"thumb": 1, "index": 2, "middle": 3, "ring": 4, "pinky": 5}  # MakeHuman's finger numbers


def _bone_name(joint: str) -> str:
    fixed = {
        "pelvis": "root",
        "spine1": "spine04",
        "spine2": "spine03",
        "spine3": "spine01",
        "neck": "neck01",
        "head": "head",
        "jaw": "jaw",
    }
    if joint in fixed:
        return fixed[joint]
    side, rest = joint.split("_", 1)
    s = {"left": "L", "right": "R"}[side]
    limb = {
        "hip": "upperleg01",
        "knee": "lowerleg01",
        "ankle": "foot",
        "foot": "toes",
        "collar": "clavicle",
        "shoulder": "upperarm01",
        "elbow": "lowerarm01",
        "wrist": "wrist",
        "eye_smplhf": "eye",
    }
    if rest in limb:
        return f"{limb[rest]}.{s}"
    return f"finger{_FINGER[rest[:-1]]}-{rest[-1]}.{s}"


#: SMPL-X joint -> bone label of the asset (anny's names where anny has the bone).
SMPLX_TO_BONE: dict[str, str] = {j: _bone_name(j) for j in SMPLX_JOINTS}
#: Bones of the anny asset that SMPL-X lacks (see the module docstring for how each is handled).
BONES_NOT_IN_SMPLX: tuple[str, ...] = (
    "pelvis.L",
    "pelvis.R",
    "upperleg02.*",
    "lowerleg02.*",
    "toe*-*.*",
    "spine05",
    "spine02",
    "shoulder01.*",
    "upperarm02.*",
    "lowerarm02.*",
    "metacarpal1-4.*",
    "neck02",
    "neck03",
)
#: Standard SMPL-X vertex ids of the COCO face keypoints (the ``smplx`` package's ``vertex_ids["smplx"]``).
SMPLX_FACE_VERTICES: dict[str, int] = {
    "nose": 9120,
    "left_eye": 9448,
    "right_eye": 9929,
    "left_ear": 6,
    "right_ear": 616,
}
#: COCO-17 keypoints given by SMPL-X joints (J_regressor rows).
COCO_FROM_JOINTS: dict[str, str] = {
    "left_shoulder": "left_shoulder",
    "right_shoulder": "right_shoulder",
    "left_elbow": "left_elbow",
    "right_elbow": "right_elbow",
    "left_wrist": "left_wrist",
    "right_wrist": "right_wrist",
    "left_hip": "left_hip",
    "right_hip": "right_hip",
    "left_knee": "left_knee",
    "right_knee": "right_knee",
    "left_ankle": "left_ankle",
    "right_ankle": "right_ankle",
}
SMPLX_ASSET_NAME = BODY_ASSETS["smplx"]
_REQUIRED = ("v_template", "f", "shapedirs", "J_regressor", "kintree_table", "weights")


class SMPLXModelError(ValueError):
    """An SMPL-X model file that cannot be converted (the message names the file and the key)."""


# ------------------------------------------------------------------------------------------ reading
def _read_pkl(path: Path) -> dict:
    from augment.safe_pickle import NumpyOnlyUnpickler

    try:
        with open(path, "rb") as f:
            data = NumpyOnlyUnpickler(f, encoding="latin1").load()
    except pickle.UnpicklingError as e:
        raise SMPLXModelError(
            f"{path}: refused to unpickle ({e}); convert the model to .npz with numpy "
            "arrays (the SMPL-X site ships SMPLX_*.npz)"
        ) from None
    except (EOFError, ValueError, TypeError, AttributeError, ImportError) as e:
        raise SMPLXModelError(f"{path}: not a readable SMPL-X pickle: {type(e).__name__}: {e}") from None
    if not isinstance(data, dict):
        raise SMPLXModelError(f"{path}: expected a dict of arrays, got {type(data).__name__}")
    return data


def load_smplx_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of an SMPL-X model file (``.npz`` or ``.pkl``) this adapter needs, validated.

    Raises:
        FileNotFoundError: no such file. SMPLXModelError: a key is missing or has the wrong shape.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: SMPL-X model file not found (SMPLX_NEUTRAL.npz from the SMPL-X site)")
    wanted = _REQUIRED + ("vt", "ft")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                # Only the arrays read here: SMPL-X's npz also holds pickled dicts (joint2num, part2num).
                d = {k: np.asarray(z[k]) for k in wanted if k in z.files}
        except ValueError as e:
            raise SMPLXModelError(f"{path}: a required array is stored as a Python object ({e})") from None
        except (OSError, EOFError) as e:
            raise SMPLXModelError(f"{path}: not a readable .npz: {e}") from None
    elif path.suffix == ".pkl":
        raw = _read_pkl(path)
        d = {}
        for k in wanted:
            if k in raw:
                v = raw[k]
                if not isinstance(v, np.ndarray):
                    raise SMPLXModelError(f"{path}: key {k!r} is a {type(v).__name__}, expected a numpy array")
                d[k] = v
    else:
        raise SMPLXModelError(f"{path}: expected an SMPL-X .npz or .pkl model file")
    missing = [k for k in _REQUIRED if k not in d]
    if missing:
        raise SMPLXModelError(
            f"{path}: SMPL-X model lacks key {missing[0]!r} (needs {', '.join(_REQUIRED)}; " f"missing: {missing})"
        )
    V = len(d["v_template"])
    J = len(SMPLX_JOINTS)
    expect = {"v_template": (V, 3), "J_regressor": (J, V), "weights": (V, J), "kintree_table": (2, J)}
    for k, shape in expect.items():
        if d[k].shape != shape:
            raise SMPLXModelError(
                f"{path}: key {k!r} has shape {d[k].shape}, expected {shape} (SMPL-X has "
                f"{J} joints; SMPL / SMPL-H files are not SMPL-X)"
            )
    f = d["f"]
    if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= V:
        raise SMPLXModelError(f"{path}: key 'f' must be (F, 3) vertex indices in [0, {V}), got shape {f.shape}")
    sd = d["shapedirs"]
    if sd.ndim != 3 or sd.shape[:2] != (V, 3) or sd.shape[2] < 1:
        raise SMPLXModelError(f"{path}: key 'shapedirs' has shape {sd.shape}, expected ({V}, 3, B)")
    if ("vt" in d) != ("ft" in d):
        raise SMPLXModelError(f"{path}: has only one of 'vt' / 'ft'; both or neither")
    if "vt" in d:
        vt, ft = d["vt"], d["ft"]
        if vt.ndim != 2 or vt.shape[1] != 2 or ft.shape != f.shape or ft.min() < 0 or ft.max() >= len(vt):
            raise SMPLXModelError(
                f"{path}: 'vt' {vt.shape} / 'ft' {ft.shape} do not form per-corner UVs of " f"'f' {f.shape}"
            )
    return d


def smplx_parents(path: Path, kintree: np.ndarray) -> np.ndarray:
    """(55,) parent joint of each joint from ``kintree_table`` (row 0 parents, row 1 joint ids)."""
    ids = kintree[1].astype(np.int64)
    col = {int(j): i for i, j in enumerate(ids)}
    if sorted(col) != list(range(len(ids))) or np.any(ids != np.arange(len(ids))):
        raise SMPLXModelError(f"{path}: 'kintree_table' row 1 must list joints 0..{len(ids) - 1} in order")
    parents = np.array([col.get(int(p), -1) for p in kintree[0].astype(np.int64)], dtype=np.int64)
    if tuple(parents.tolist()) != SMPLX_PARENTS:
        bad = [SMPLX_JOINTS[j] for j in range(len(parents)) if parents[j] != SMPLX_PARENTS[j]]
        raise SMPLXModelError(f"{path}: 'kintree_table' is not SMPL-X's tree (joints with other parents: {bad})")
    return parents


# -------------------------------------------------------------------------------------------- UVs
def region_cylinder_uv(
    vertices: np.ndarray, faces: np.ndarray, face_region: np.ndarray, size: int = UV_ATLAS_SIZE, margin_texels: int = 4
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fallback UVs: one horizontal atlas band per body region, a cylindrical map about y within each band.

    Within a region's band, ``u`` is the angle about the vertical line through the region's centroid and
    ``v`` the height, both normalised to the band (less ``margin_texels`` on each side). Faces across the
    cylinder's seam are unwrapped (``u + 1`` on the corners past it) and the band squeezed to fit.

    Returns:
        uv (3F, 2) float32 per face corner (v up), face_uv (F, 3) int32, uv_region (size, size) uint8.
    """
    F = len(faces)
    uv = np.zeros((F, 3, 2))
    present = [r for r in range(len(REGIONS)) if np.any(face_region == r)]
    atlas = np.zeros((size, size), dtype=np.uint8)
    rows = np.linspace(0, size, len(present) + 1).round().astype(int)
    m = margin_texels / size
    for b, r in enumerate(present):
        sel = np.nonzero(face_region == r)[0]
        p = vertices[faces[sel]]  # (n, 3, 3)
        c = p.reshape(-1, 3).mean(0)
        u = (np.arctan2(p[..., 0] - c[0], p[..., 2] - c[2]) + np.pi) / (2 * np.pi)  # (n, 3) in [0, 1]
        seam = u.max(1) - u.min(1) > 0.5
        u[seam] = np.where(u[seam] < 0.5, u[seam] + 1.0, u[seam])
        u = u / max(u.max(), 1.0)
        y = p[..., 1]
        h = (y - y.min()) / max(np.ptp(y), 1e-9)
        # Atlas row 0 is v = 1: band b spans rows [rows[b], rows[b + 1]).
        v_top, v_bot = 1.0 - rows[b] / size - m, 1.0 - rows[b + 1] / size + m
        uv[sel, :, 0] = m + u * (1.0 - 2 * m)
        uv[sel, :, 1] = v_bot + h * (v_top - v_bot)
        atlas[rows[b] : rows[b + 1]] = r
    face_uv = np.arange(3 * F, dtype=np.int32).reshape(F, 3)
    return uv.reshape(-1, 2).astype(np.float32), face_uv, atlas


# ------------------------------------------------------------------------------------- conversion
def _build_key(sha: str, components: int, top_k: int) -> str:
    return f"v{ASSET_VERSION} smplx sha1={sha} components={components} top_k={top_k}"


def _sha1(path: Path) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()


def smplx_asset_is_current(out: str | Path, model_path: str | Path, components: int = 10, top_k: int = 4) -> bool:
    """True when ``out`` was converted from this very model file with these options."""
    out = Path(out)
    if not out.is_file() or not Path(model_path).is_file():
        return False
    try:
        with np.load(out, allow_pickle=False) as z:
            key = str(z["build_key"]) if "build_key" in z.files else ""
    except (OSError, ValueError):
        return False
    return key == _build_key(_sha1(Path(model_path)), components, top_k)


def _sparse_rows(dense: np.ndarray, path: Path, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = [np.nonzero(np.abs(r) > 1e-7)[0] for r in dense]
    for name, r, w in zip(names, rows, dense, strict=True):
        if len(r) == 0 or abs(w[r].sum()) < 1e-6:
            raise SMPLXModelError(f"{path}: 'J_regressor' row of keypoint {name!r} is empty")
    ptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int32)
    index = np.concatenate(rows).astype(np.int32)
    weight = np.concatenate([dense[k, r] / dense[k, r].sum() for k, r in enumerate(rows)]).astype(np.float32)
    return ptr, index, weight


def build_smplx_asset(
    model_path: str | Path,
    out: str | Path | None = None,
    components: int = 10,
    top_k: int = 4,
    face_vertices: dict[str, int] | None = None,
    verbose: bool = True,
) -> Path:
    """Convert an SMPL-X model file to a body asset at ``out`` (default ``<outputs>/cache/human/smplx_body.npz``).

    Args:
        model_path: ``SMPLX_{NEUTRAL,MALE,FEMALE}.npz`` or ``.pkl``.
        components: shape components kept (SMPL-X's betas, ~N(0, 1) by construction; at most 300 from a
            v1.1 file, 10 from a v1.0 file whose shapedirs hold 10 shape + 10 expression directions).
        top_k: skinning weights kept per vertex, renormalised.
        face_vertices: vertex ids of the COCO face keypoints (default :data:`SMPLX_FACE_VERTICES`).
    Raises:
        SMPLXModelError: the file lacks a key, has a wrong shape, or is not SMPL-X (names the file and key).
    """
    t0 = time.perf_counter()
    model_path = Path(model_path)
    out = Path(out) if out else default_asset_path("smplx")
    d = load_smplx_arrays(model_path)
    parents = smplx_parents(model_path, d["kintree_table"])
    v = d["v_template"].astype(np.float64)
    V, J = len(v), len(SMPLX_JOINTS)
    J_reg = d["J_regressor"].astype(np.float64)
    heads = J_reg @ v
    idx = {n: i for i, n in enumerate(SMPLX_JOINTS)}
    if not (heads[idx["left_hip"], 0] > heads[idx["right_hip"], 0] and heads[idx["head"], 1] > heads[0, 1]):
        raise SMPLXModelError(
            f"{model_path}: 'v_template' / 'J_regressor' joints are not in SMPL-X's axes "
            "(x = the body's left, y = up)"
        )

    # Shape: SMPL-X's first shape directions (the expression directions follow them in 'shapedirs').
    sd = d["shapedirs"].astype(np.float64)
    available = 300 if sd.shape[2] >= 300 else min(sd.shape[2], 10)
    S = min(int(components), available)
    if S < 1:
        raise SMPLXModelError(f"{model_path}: 'shapedirs' has no shape directions")
    basis_v = np.transpose(sd[:, :, :S], (2, 0, 1))  # (S, V, 3)
    basis_j = np.einsum("jv,svc->sjc", J_reg, basis_v)
    basis = np.concatenate([basis_v, basis_j], axis=1)

    w_all = d["weights"].astype(np.float64)
    k = min(int(top_k), J)
    order = np.argsort(-w_all, axis=1, kind="stable")[:, :k]
    skin_w = np.take_along_axis(w_all, order, axis=1)
    kept = skin_w.sum(1)
    if np.any(kept <= 1e-8):
        raise SMPLXModelError(
            f"{model_path}: 'weights' has vertices without skinning weight " f"(first: {int(np.argmax(kept <= 1e-8))})"
        )
    skin_w /= kept[:, None]

    # COCO-17 regressor: face keypoints on vertices, body keypoints from the joint regressor.
    from augment.human.body import COCO_KEYPOINTS

    fv = dict(SMPLX_FACE_VERTICES if face_vertices is None else face_vertices)
    dense = np.zeros((17, V))
    for kk, name in enumerate(COCO_KEYPOINTS):
        if name in COCO_FROM_JOINTS:
            dense[kk] = J_reg[idx[COCO_FROM_JOINTS[name]]]
        else:
            if name not in fv:
                raise SMPLXModelError(f"face_vertices lacks keypoint {name!r}")
            vid = int(fv[name])
            if not 0 <= vid < V:
                raise SMPLXModelError(
                    f"{model_path}: keypoint {name!r} is vertex {vid} but 'v_template' has "
                    f"{V} vertices (SMPL-X has 10475; give face_vertices for another mesh)"
                )
            dense[kk, vid] = 1.0
    kp_ptr, kp_index, kp_weight = _sparse_rows(dense, model_path, list(COCO_KEYPOINTS))

    labels = [SMPLX_TO_BONE[j] for j in SMPLX_JOINTS]
    faces = d["f"].astype(np.int32)
    vertex_region = _regions(v, labels, order, skin_w, heads)
    face_region = np.array(
        [np.bincount(vertex_region[f], minlength=len(REGIONS)).argmax() for f in faces], dtype=np.uint8
    )
    if "vt" in d:
        uv = d["vt"].astype(np.float32)
        face_uv = d["ft"].astype(np.int32)
        uv_region = _uv_region_atlas(uv, face_uv, face_region, UV_ATLAS_SIZE)
        uv_kind = "the file's vt/ft"
    else:
        uv, face_uv, uv_region = region_cylinder_uv(v, faces, face_region)
        uv_kind = "per-region cylindrical fallback"

    sha = _sha1(model_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(out, "wb") as fh:
        np.savez_compressed(
            fh,
            version=np.int32(ASSET_VERSION),
            source=np.str_(f"smplx {model_path.name} sha1={sha}"),
            rest_vertices=v.astype(np.float32),
            bone_heads=heads.astype(np.float32),
            shape_basis=basis.astype(np.float32),
            shape_std=np.ones(S, dtype=np.float32),
            bone_parents=parents.astype(np.int16),
            bone_labels=np.array(labels),
            source_joint_names=np.array(SMPLX_JOINTS),
            faces=faces,
            uv=uv,
            face_uv=face_uv,
            skin_indices=order.astype(np.int16),
            skin_weights=skin_w.astype(np.float32),
            keypoint_ptr=kp_ptr,
            keypoint_index=kp_index,
            keypoint_weight=kp_weight,
            keypoint_labels=np.array(COCO_KEYPOINTS),
            vertex_region=vertex_region,
            uv_region=uv_region,
            build_key=np.str_(_build_key(sha, int(components), int(top_k))),
        )
    if verbose:
        stature = np.ptp(v[:, 1])
        print(
            f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) from {model_path} in "
            f"{time.perf_counter() - t0:.1f} s: V={V} F={len(faces)} J={J}, {S} shape components, "
            f"top-{k} skinning keeps >= {kept.min():.3f} of the weight, UVs: {uv_kind}; stature {stature:.2f} m"
        )
    return out


def build_from_options(opts: dict[str, str]) -> Path | None:
    """``python -m augment.human.asset build source=smplx ...``: the options after ``build`` (strings)."""
    allowed = ("source", "model_path", "out", "components", "top_k", "force")
    unknown = [k for k in opts if k not in allowed]
    if unknown:
        raise SystemExit(f"unknown option {unknown[0]!r} for source=smplx; options: {', '.join(allowed)}")
    if not opts.get("model_path"):
        raise SystemExit("source=smplx needs model_path=/path/SMPLX_NEUTRAL.npz (or .pkl)")
    model_path = Path(opts["model_path"])
    out = Path(opts["out"]) if opts.get("out") else default_asset_path("smplx")
    components, top_k = int(opts.get("components", 10)), int(opts.get("top_k", 4))
    force = opts.get("force", "false").lower() in ("1", "true", "yes")
    if not force and smplx_asset_is_current(out, model_path, components, top_k):
        print(f"{out} is current (converted from {model_path}); nothing to do (force=true rebuilds)")
        return None
    try:
        return build_smplx_asset(model_path, out, components=components, top_k=top_k)
    except (SMPLXModelError, FileNotFoundError) as e:
        raise SystemExit(str(e)) from None


__all__ = [
    "SMPLX_JOINTS",
    "SMPLX_PARENTS",
    "SMPLX_TO_BONE",
    "BONES_NOT_IN_SMPLX",
    "SMPLX_FACE_VERTICES",
    "SMPLX_ASSET_NAME",
    "SMPLXModelError",
    "load_smplx_arrays",
    "build_smplx_asset",
    "smplx_asset_is_current",
    "region_cylinder_uv",
    "build_from_options",
]
