"""Camera and pose conventions of ApolloCar3D, and the geometry of the paper's part motion.

Everything about frames lives here (STYLE.md, "one concept, one home").

Frames
------
* **model frame**: vertices as stored in an ApolloCar3D model file, metres.
* **camera frame**: x right, y down, z forward, metres (OpenCV convention).
* **pixel coordinates** ``(u, v)``: u to the right, v down; the *centre* of pixel ``(col, row)`` is at
  ``(u, v) = (col, row)`` (OpenCV convention). A continuous point falls in pixel ``round(u), round(v)``.

Pose
----
An ApolloCar3D pose is ``[roll, pitch, yaw, x, y, z]`` (radians, metres). The official devkit negates the
stored model's x and y, then applies ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (right-handed rotations about
the camera axes) and the translation ``t``. We fold the negation into one matrix, the paper's ``R_g``::

    X_cam = R_g @ v_model + t_g,     R_g = Rz(yaw) @ Ry(pitch) @ Rx(roll) @ diag(-1, -1, 1)

so eq. 1 and eq. 2 of the paper apply to stored model coordinates unchanged.
"""

from __future__ import annotations

import numpy as np

#: ApolloCar3D image size (width, height) in pixels.
APOLLO_IMAGE_SIZE: tuple[int, int] = (3384, 2710)

#: Camera_5 intrinsics (fx, fy, cx, cy) of the ApolloScape devkit, for 3384 x 2710 images.
_CAMERA_5 = (2304.54786556982, 2305.875668062, 1686.23787612802, 1354.98486439791)
#: Camera_6 intrinsics of the devkit.
_CAMERA_6 = (2300.39065314361, 2301.31478860597, 1713.21615190657, 1342.91100799715)


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) float64 pinhole matrix from focal lengths and principal point (pixels)."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


APOLLO_CAMERA_5: np.ndarray = intrinsics(*_CAMERA_5)
APOLLO_CAMERA_6: np.ndarray = intrinsics(*_CAMERA_6)
APOLLO_CAMERA_5.setflags(write=False)
APOLLO_CAMERA_6.setflags(write=False)

#: The devkit's negation of the model's x and y axes.
_MODEL_FLIP = np.diag([-1.0, -1.0, 1.0])


def scale_intrinsics(K: np.ndarray, src_size: tuple[int, int], dst_size: tuple[int, int]) -> np.ndarray:
    """K for an image resized from ``src_size`` to ``dst_size`` (both ``(width, height)``).

    Uses the pixel-centre convention of ``cv2.resize``: ``u_dst = (u_src + 0.5) * s - 0.5``.
    """
    sx = dst_size[0] / src_size[0]
    sy = dst_size[1] / src_size[1]
    K = np.asarray(K, dtype=np.float64)
    out = K.copy()
    out[0, 0] = K[0, 0] * sx
    out[0, 1] = K[0, 1] * sx
    out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    out[1, 1] = K[1, 1] * sy
    out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return out


def euler_to_rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) float64 ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``; angles in radians about camera x, y, z."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def rotation_to_euler(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`euler_to_rotation`: ``(roll, pitch, yaw)`` in radians, pitch in [-pi/2, pi/2]."""
    R = np.asarray(R, dtype=np.float64)
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def pose_to_rt(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's ``(R_g, t_g)`` for an ApolloCar3D pose, acting on stored model coordinates.

    Args:
        pose: (6,) ``[roll, pitch, yaw, x, y, z]``, radians and metres.
    Returns:
        ``R_g`` (3, 3) float64 (includes the devkit's x/y negation; det = +1) and ``t_g`` (3,) float64.
    """
    pose = np.asarray(pose, dtype=np.float64).reshape(6)
    R = euler_to_rotation(pose[0], pose[1], pose[2]) @ _MODEL_FLIP
    return R, pose[3:6].copy()


def rt_to_pose(R_g: np.ndarray, t_g: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pose_to_rt`: (6,) pose from ``R_g`` (including the devkit flip) and ``t_g``."""
    roll, pitch, yaw = rotation_to_euler(np.asarray(R_g) @ _MODEL_FLIP)
    return np.array([roll, pitch, yaw, *np.asarray(t_g, dtype=np.float64).reshape(3)])


def model_to_camera(vertices: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Pose model vertices in the camera frame, as the ApolloCar3D devkit does.

    Args:
        vertices: (V, 3) model frame, metres, as stored in the model file.
        pose: (6,) ``[roll, pitch, yaw, x, y, z]``.
    Returns:
        (V, 3) float64, camera frame, metres.
    """
    R, t = pose_to_rt(pose)
    return np.asarray(vertices, dtype=np.float64) @ R.T + t


def camera_to_model(points_cam: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Inverse of :func:`model_to_camera`: (N, 3) camera frame -> (N, 3) model frame."""
    R, t = pose_to_rt(pose)
    return (np.asarray(points_cam, dtype=np.float64) - t) @ R


def project(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Perspective projection ``pi(K @ P)`` of camera-frame points.

    Args:
        points_cam: (N, 3) camera frame, metres.
        K: (3, 3) intrinsics.
    Returns:
        ``uv`` (N, 2) float64 pixel coordinates (NaN where z <= 0) and ``z`` (N,) float64 depth, metres.
    """
    P = np.asarray(points_cam, dtype=np.float64)
    z = P[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        h = P @ np.asarray(K, dtype=np.float64).T
        uv = h[:, :2] / h[:, 2:3]
    uv[z <= 0] = np.nan
    return uv, z.copy()


def pixel_rays(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``K^-1 @ (u, v, 1)``: (N, 2) pixels -> (N, 3) camera-frame ray directions with z = 1."""
    uv = np.asarray(uv, dtype=np.float64)
    h = np.concatenate([uv, np.ones((uv.shape[0], 1))], axis=1)
    return h @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T


def backproject(
    uv: np.ndarray, depth: np.ndarray, K: np.ndarray, R_g: np.ndarray | None = None, t_g: np.ndarray | None = None
) -> np.ndarray:
    """Paper eq. 1: ``P = R_g^-1 (D(u) K^-1 u_dot - t_g)``.

    Args:
        uv: (N, 2) pixel coordinates.
        depth: (N,) camera z in metres (the rasteriser's depth, not ray length).
        K: (3, 3) intrinsics.
        R_g, t_g: object pose (see :func:`pose_to_rt`); omitted -> the result stays in the camera frame.
    Returns:
        (N, 3) float64 points in the model frame (or camera frame), metres.
    """
    P = pixel_rays(uv, K) * np.asarray(depth, dtype=np.float64)[:, None]
    if R_g is None:
        return P
    t = np.zeros(3) if t_g is None else np.asarray(t_g, dtype=np.float64)
    # R_g is orthonormal: R_g^-1 x == x @ R_g for row vectors.
    return (P - t) @ np.asarray(R_g, dtype=np.float64)


def axis_angle_rotation(direction: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about unit-normalised ``direction`` (right-hand rule)."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"rotation axis direction must be non-zero and finite, got {d.tolist()}")
    x, y, z = d / n
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


def rotate_about_hinge(points: np.ndarray, origin: np.ndarray, direction: np.ndarray, angle: float) -> np.ndarray:
    """The part motion inside eq. 2: ``R_o (P - t_o) + t_o``.

    Args:
        points: (N, 3) model frame, metres.
        origin: (3,) a point on the hinge axis, ``t_o``, model frame.
        direction: (3,) hinge direction (need not be unit).
        angle: radians, right-hand rule about ``direction``.
    Returns:
        (N, 3) float64 moved points, model frame.
    """
    R_o = axis_angle_rotation(direction, angle)
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    return (np.asarray(points, dtype=np.float64) - o) @ R_o.T + o


def move_pixels(
    uv: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    R_g: np.ndarray,
    t_g: np.ndarray,
    hinge_origin: np.ndarray,
    hinge_direction: np.ndarray,
    angle: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Paper eqs. 1-2: where the pixels of a part land when the part turns about its hinge.

    ``u' = pi(K (R_g (R_o (P - t_o) + t_o) + t_g))`` with ``P`` from eq. 1. The paper floors ``u'``;
    with this module's pixel-centre convention the pixel is ``round(u')`` (done by the caller).

    Args:
        uv: (N, 2) source pixels; depth: (N,) camera z, metres.
        K, R_g, t_g: camera and object pose; hinge_*: model frame; angle: radians.
    Returns:
        ``uv_new`` (N, 2) float64 (NaN behind the camera) and ``z_new`` (N,) float64 metres.
    """
    P = backproject(uv, depth, K, R_g, t_g)
    moved = rotate_about_hinge(P, hinge_origin, hinge_direction, angle)
    return project(moved @ np.asarray(R_g).T + t_g, K)
