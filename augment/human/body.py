"""The human body model behind a small interface: shaped and posed mesh, UVs, joints, COCO-17 keypoints.

:class:`BodyModel` reads the asset written by :mod:`augment.human.asset` (no anny, torch or warp-lang
import) and skins it with numpy linear-blend skinning.

Frames and pose convention
--------------------------
Body frame: x = the body's left, y = up, z = forward, metres (SMPL's axes). A pose is one rotation per
bone, ``rotations`` (J, 3, 3) float64, each *relative to the rest pose and expressed in rest-world axes*
(SMPL's convention: the rest skeleton has identity joint frames). Forward kinematics::

    W_root = D_root,                     p_root = h_root + translation
    W_j    = W_parent(j) @ D_j,          p_j    = p_parent + W_parent @ (h_j - h_parent)

and a vertex ``v`` moves to ``sum_k w_k (W_k (v - h_k) + p_k)`` over its ``k`` skinning bones. The rest
pose is MakeHuman's A-pose (arms ~48 degrees below horizontal, forearms bent slightly forward).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augment.human.asset import REGION_INDEX, REGIONS, ensure_asset

#: COCO-17 keypoint names, in COCO order.
COCO_KEYPOINTS: tuple[str, ...] = (
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
)
#: Index pairs swapped by a left/right mirror of the keypoints.
COCO_FLIP = (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15)


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: (..., 3) axis-angle (radians) -> (..., 3, 3) float64 rotation matrices."""
    r = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    k = r / np.maximum(theta, 1e-12)
    x, y, z = k[..., 0], k[..., 1], k[..., 2]
    c, s = np.cos(theta[..., 0]), np.sin(theta[..., 0])
    C = 1.0 - c
    R = np.stack(
        [
            c + x * x * C,
            x * y * C - z * s,
            x * z * C + y * s,
            y * x * C + z * s,
            c + y * y * C,
            y * z * C - x * s,
            z * x * C - y * s,
            z * y * C + x * s,
            c + z * z * C,
        ],
        axis=-1,
    ).reshape(r.shape[:-1] + (3, 3))
    return R


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of smallest angle taking direction ``a`` to direction ``b``."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    c = float(np.clip(a @ b, -1.0, 1.0))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return rotvec_to_matrix(np.pi * perp / np.linalg.norm(perp))
    return rotvec_to_matrix(axis / s * np.arctan2(s, c))


@dataclass
class PosedBody:
    """A shaped, posed body (body frame unless transformed).

    Attributes:
        vertices: (V, 3) float64 skinned vertices, metres.
        joints: (J, 3) float64 posed bone heads.
        world_rotations: (J, 3, 3) float64 ``W_j``.
        rotations: (J, 3, 3) float64 the local rotations ``D_j`` that produced it.
        rest_heads: (J, 3) float64 rest bone heads of this shape.
        keypoints: (17, 3) float64 COCO-17 keypoints regressed from ``vertices``.
    """

    vertices: np.ndarray
    joints: np.ndarray
    world_rotations: np.ndarray
    rotations: np.ndarray
    rest_heads: np.ndarray
    keypoints: np.ndarray

    def transformed(self, R: np.ndarray, t: np.ndarray) -> PosedBody:
        """The same body under the rigid map ``x -> R x + t`` (e.g. body frame -> car or camera frame)."""
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        return PosedBody(
            self.vertices @ R.T + t,
            self.joints @ R.T + t,
            R @ self.world_rotations,
            self.rotations,
            self.rest_heads,
            self.keypoints @ R.T + t,
        )


class BodyModel:
    """A skinned human body from the exported anny asset (see :mod:`augment.human.asset`).

    Args:
        path: the ``.npz`` asset; default ``augment.human.asset.default_asset_path()``, built on first
            use when missing (which needs the ``anny`` package once).
    """

    def __init__(self, path: str | Path | None = None):
        self.path = ensure_asset(path)
        with np.load(self.path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        need = (
            "rest_vertices",
            "bone_heads",
            "shape_basis",
            "bone_parents",
            "bone_labels",
            "faces",
            "uv",
            "face_uv",
            "skin_indices",
            "skin_weights",
            "keypoint_ptr",
            "keypoint_index",
            "keypoint_weight",
            "vertex_region",
            "uv_region",
        )
        missing = [k for k in need if k not in d]
        if missing:
            raise ValueError(
                f"{self.path}: body asset lacks fields {missing}; rebuild it with "
                "'python -m augment.human.asset build'"
            )
        self.rest_vertices = d["rest_vertices"].astype(np.float64)
        self.rest_heads = d["bone_heads"].astype(np.float64)
        self.shape_basis = d["shape_basis"].astype(np.float64)
        self.parents = d["bone_parents"].astype(np.int64)
        self.bone_labels: list[str] = [str(s) for s in d["bone_labels"]]
        self.faces = d["faces"].astype(np.int64)
        self.uv = d["uv"].astype(np.float64)
        self.face_uv = d["face_uv"].astype(np.int64)
        self.skin_indices = d["skin_indices"].astype(np.int64)
        self.skin_weights = d["skin_weights"].astype(np.float64)
        self.skin_weights /= self.skin_weights.sum(1, keepdims=True)  # float32 storage -> exact partition of unity
        self.keypoint_ptr = d["keypoint_ptr"].astype(np.int64)
        self.keypoint_index = d["keypoint_index"].astype(np.int64)
        self.keypoint_weight = d["keypoint_weight"].astype(np.float64)
        self.vertex_region = d["vertex_region"]
        self.uv_region = d["uv_region"]
        V, J = len(self.rest_vertices), len(self.rest_heads)
        if self.shape_basis.shape[1:] != (V + J, 3):
            raise ValueError(f"{self.path}: shape_basis is {self.shape_basis.shape}, expected (S, {V + J}, 3)")
        if np.any(self.parents[1:] >= np.arange(1, J)) or self.parents[0] != -1:
            raise ValueError(f"{self.path}: bone_parents must list parents before children with root -1")
        self.bone_index = {n: i for i, n in enumerate(self.bone_labels)}
        self._kp_rows = np.repeat(np.arange(17), np.diff(self.keypoint_ptr))
        # Palm centre in the rest pose, carried by the wrist bone: the point that IK brings to a target.
        self.palm_rest = {}
        for side in ("L", "R"):
            w = self.rest_heads[self.bone_index[f"wrist.{side}"]]
            k = self.rest_heads[self.bone_index[f"finger3-1.{side}"]]
            self.palm_rest[side] = 0.5 * (w + k)
        self.face_region = self._face_regions()

    # ----------------------------------------------------------------------------------------- shape
    @property
    def num_shape(self) -> int:
        return self.shape_basis.shape[0]

    @property
    def num_bones(self) -> int:
        return len(self.bone_labels)

    def bone(self, name: str) -> int:
        try:
            return self.bone_index[name]
        except KeyError:
            raise KeyError(f"{self.path}: no bone {name!r}") from None

    def shaped(self, betas: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Rest vertices (V, 3) and bone heads (J, 3) for shape coefficients ``betas`` (S,), ~N(0, 1)."""
        if betas is None:
            return self.rest_vertices, self.rest_heads
        b = np.asarray(betas, dtype=np.float64).reshape(-1)
        if b.size > self.num_shape:
            raise ValueError(f"betas has {b.size} entries, the asset has {self.num_shape} shape components")
        off = np.tensordot(b, self.shape_basis[: b.size], axes=1)
        V = len(self.rest_vertices)
        return self.rest_vertices + off[:V], self.rest_heads + off[V:]

    # ------------------------------------------------------------------------------------------ pose
    def identity_pose(self) -> np.ndarray:
        """(J, 3, 3) identity rotations: the rest pose."""
        return np.broadcast_to(np.eye(3), (self.num_bones, 3, 3)).copy()

    def forward_kinematics(
        self, rotations: np.ndarray, heads: np.ndarray, translation: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """World rotations ``W`` (J, 3, 3) and posed heads ``p`` (J, 3) (see the module docstring)."""
        D = np.asarray(rotations, dtype=np.float64)
        J = self.num_bones
        if D.shape != (J, 3, 3):
            raise ValueError(f"rotations must be ({J}, 3, 3), got {D.shape}")
        W = np.empty_like(D)
        p = np.empty((J, 3))
        W[0] = D[0]
        p[0] = heads[0] + (0.0 if translation is None else np.asarray(translation, dtype=np.float64))
        par = self.parents
        offsets = heads - heads[np.maximum(par, 0)]
        for j in range(1, J):
            q = par[j]
            W[j] = W[q] @ D[j]
            p[j] = p[q] + W[q] @ offsets[j]
        return W, p

    def skin(
        self,
        rest_vertices: np.ndarray,
        heads: np.ndarray,
        W: np.ndarray,
        p: np.ndarray,
        vertex_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        """Linear-blend skinning of (a subset of) the rest vertices -> (N, 3) float64."""
        idx = self.skin_indices if vertex_ids is None else self.skin_indices[vertex_ids]
        w = self.skin_weights if vertex_ids is None else self.skin_weights[vertex_ids]
        v = rest_vertices if vertex_ids is None else rest_vertices[vertex_ids]
        b = p - np.einsum("jab,jb->ja", W, heads)  # translation of each bone's skinning transform
        M = np.einsum("nk,nkab->nab", w, W[idx])
        t = np.einsum("nk,nka->na", w, b[idx])
        return np.einsum("nab,nb->na", M, v) + t

    def keypoints(self, vertices: np.ndarray) -> np.ndarray:
        """(17, 3) COCO-17 keypoints regressed from (V, 3) posed vertices."""
        out = np.zeros((17, 3))
        np.add.at(out, self._kp_rows, vertices[self.keypoint_index] * self.keypoint_weight[:, None])
        return out

    def pose(
        self, rotations: np.ndarray, betas: np.ndarray | None = None, translation: np.ndarray | None = None
    ) -> PosedBody:
        """Shape, pose and skin the body (body frame).

        Args:
            rotations: (J, 3, 3) local rotations (module docstring).
            betas: (S,) shape coefficients or None for the mean shape.
            translation: (3,) added to the root's position, metres.
        """
        rest_v, heads = self.shaped(betas)
        W, p = self.forward_kinematics(rotations, heads, translation)
        verts = self.skin(rest_v, heads, W, p)
        return PosedBody(verts, p, W, np.asarray(rotations, dtype=np.float64), heads, self.keypoints(verts))

    def palm(
        self, side: str, heads: np.ndarray, W: np.ndarray, p: np.ndarray, betas_rest_palm: np.ndarray | None = None
    ) -> np.ndarray:
        """(3,) posed palm centre of hand ``side`` ('L' or 'R'), carried rigidly by the wrist bone."""
        j = self.bone(f"wrist.{side}")
        rest = self.palm_point_rest(side, heads) if betas_rest_palm is None else betas_rest_palm
        return W[j] @ (rest - heads[j]) + p[j]

    def palm_point_rest(self, side: str, heads: np.ndarray) -> np.ndarray:
        return 0.5 * (heads[self.bone(f"wrist.{side}")] + heads[self.bone(f"finger3-1.{side}")])

    # ----------------------------------------------------------------------------------- regions
    def _face_regions(self) -> np.ndarray:
        r = self.vertex_region[self.faces]  # (F, 3)
        counts = np.stack([(r == k).sum(1) for k in range(len(REGIONS))], axis=1)
        return counts.argmax(1).astype(np.uint8)

    def region_vertices(self, *names: str) -> np.ndarray:
        """Indices of the vertices in the named regions (:data:`augment.human.asset.REGIONS`)."""
        ids = [REGION_INDEX[n] for n in names]
        return np.nonzero(np.isin(self.vertex_region, ids))[0]

    def hand_vertices(self, side: str, min_weight: float = 0.3) -> np.ndarray:
        """Vertices of hand ``side`` ('L'/'R'): wrist, metacarpals, fingers and the forearm's twist bone."""
        sel = np.array(
            [
                lbl.endswith(f".{side}") and lbl.startswith(("wrist", "finger", "metacarpal", "lowerarm02"))
                for lbl in self.bone_labels
            ]
        )
        w = (self.skin_weights * sel[self.skin_indices]).sum(1)
        return np.nonzero(w >= min_weight)[0]

    def bone_vertices(self, prefixes: tuple[str, ...], min_weight: float = 0.5) -> np.ndarray:
        """Vertices whose weights on bones starting with any of ``prefixes`` sum to >= ``min_weight``."""
        sel = np.array([lbl.startswith(prefixes) for lbl in self.bone_labels])
        w = (self.skin_weights * sel[self.skin_indices]).sum(1)
        return np.nonzero(w >= min_weight)[0]


_MODELS: dict[str, BodyModel] = {}


def load_body_model(path: str | Path | None = None) -> BodyModel:
    """A process-wide cached :class:`BodyModel` (DataLoader workers each load the ~2 MB asset once)."""
    key = str(Path(path).resolve()) if path else ""
    if key not in _MODELS:
        _MODELS[key] = BodyModel(path)
    return _MODELS[key]
