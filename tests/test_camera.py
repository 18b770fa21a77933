import numpy as np
import pytest

from augment import camera as cam


def test_euler_matches_devkit_order_and_roundtrips(rng):
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-1.4, 1.4, 3)
        R = cam.euler_to_rotation(roll, pitch, yaw)
        # Rz(yaw) Ry(pitch) Rx(roll) applied to unit axes, built independently.
        c, s = np.cos, np.sin
        Rx = np.array([[1, 0, 0], [0, c(roll), -s(roll)], [0, s(roll), c(roll)]])
        Ry = np.array([[c(pitch), 0, s(pitch)], [0, 1, 0], [-s(pitch), 0, c(pitch)]])
        Rz = np.array([[c(yaw), -s(yaw), 0], [s(yaw), c(yaw), 0], [0, 0, 1]])
        np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-12)
        np.testing.assert_allclose(cam.rotation_to_euler(R), (roll, pitch, yaw), atol=1e-9)


def test_model_to_camera_negates_x_and_y_then_rotates():
    v = np.array([[1.0, 2.0, 3.0]])
    pose = np.array([0.0, 0.0, 0.0, 10.0, 20.0, 30.0])
    np.testing.assert_allclose(cam.model_to_camera(v, pose), [[9.0, 18.0, 33.0]])
    pose = np.array([0.0, 0.0, np.pi / 2, 0.0, 0.0, 0.0])  # yaw: x -> y about camera z
    np.testing.assert_allclose(cam.model_to_camera(v, pose), [[2.0, -1.0, 3.0]], atol=1e-12)
    R, _ = cam.pose_to_rt(pose)
    assert np.isclose(np.linalg.det(R), 1.0)


def test_pose_roundtrip(rng):
    for _ in range(10):
        pose = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-5, 5, 3)])
        R, t = cam.pose_to_rt(pose)
        np.testing.assert_allclose(cam.rt_to_pose(R, t), pose, atol=1e-9)
        v = rng.normal(size=(5, 3))
        np.testing.assert_allclose(cam.camera_to_model(cam.model_to_camera(v, pose), pose), v, atol=1e-12)


def test_backproject_then_project_returns_the_pixel(rng):
    K = cam.scale_intrinsics(cam.APOLLO_CAMERA_5, cam.APOLLO_IMAGE_SIZE, (846, 677))
    uv = rng.uniform([0, 0], [846, 677], size=(100, 2))
    depth = rng.uniform(2, 60, 100)
    pose = np.array([0.15, 0.4, -3.1, 1.0, 2.0, 15.0])
    R, t = cam.pose_to_rt(pose)
    P = cam.backproject(uv, depth, K, R, t)  # eq. 1, model frame
    uv2, z2 = cam.project(cam.model_to_camera(P, pose), K)
    np.testing.assert_allclose(uv2, uv, atol=1e-9)
    np.testing.assert_allclose(z2, depth, rtol=1e-12)


def test_scale_intrinsics_follows_cv2_resize_centres():
    K = cam.APOLLO_CAMERA_5
    Kh = cam.scale_intrinsics(K, (3384, 2710), (1692, 1355))
    # A point at source pixel centre u maps to (u + 0.5) / 2 - 0.5 in the half-size image.
    X = np.array([[0.3, -0.2, 5.0]])
    u_full, _ = cam.project(X, K)
    u_half, _ = cam.project(X, Kh)
    np.testing.assert_allclose(u_half, (u_full + 0.5) * 0.5 - 0.5, atol=1e-9)
    assert cam.APOLLO_CAMERA_5[0, 0] == pytest.approx(2304.54786556982)


def test_rotate_about_hinge_keeps_axis_fixed_and_distances(rng):
    origin = np.array([0.5, -0.2, 1.0])
    direction = np.array([0.0, 2.0, 0.0])
    P = rng.normal(size=(50, 3))
    Q = cam.rotate_about_hinge(P, origin, direction, np.deg2rad(40))
    on_axis = origin + np.outer(rng.normal(size=5), direction)
    np.testing.assert_allclose(cam.rotate_about_hinge(on_axis, origin, direction, 1.0), on_axis, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(Q - origin, axis=1), np.linalg.norm(P - origin, axis=1))
    # right-hand rule: +x about +y goes to -z
    out = cam.rotate_about_hinge(np.array([[1.0, 0, 0]]), np.zeros(3), [0, 1, 0], np.pi / 2)
    np.testing.assert_allclose(out, [[0, 0, -1.0]], atol=1e-12)
    with pytest.raises(ValueError, match="non-zero"):
        cam.axis_angle_rotation([0, 0, 0], 1.0)


def test_move_pixels_zero_angle_is_identity(rng):
    K = cam.scale_intrinsics(cam.APOLLO_CAMERA_5, cam.APOLLO_IMAGE_SIZE, (846, 677))
    R, t = cam.pose_to_rt(np.array([0.1, 0.2, 3.0, 0.0, 1.5, 12.0]))
    uv = rng.uniform(0, 600, size=(30, 2))
    d = rng.uniform(5, 20, 30)
    uv2, z2 = cam.move_pixels(uv, d, K, R, t, [0, 0, 1.0], [0, 1.0, 0], 0.0)
    np.testing.assert_allclose(uv2, uv, atol=1e-9)
    np.testing.assert_allclose(z2, d)


def test_real_poses_put_real_cars_upright_on_one_road(real_models, real_poses):
    """The devkit convention: model -y is the car's up, and all cars of all images stand on one road plane
    (a plane below the camera, tilted by the camera's ~0.17 rad pitch)."""
    planes = []
    for stem, cars in real_poses:
        bottoms = []
        for c in cars:
            R, t = cam.pose_to_rt(c.pose)
            up_cam = R @ np.array([0.0, -1.0, 0.0])
            assert up_cam[1] < -0.9, f"{stem}: car {c.car_id} is not upright (model up -> {up_cam})"
            model = real_models.get(c.car_id) or next(iter(real_models.values()))
            X = cam.model_to_camera(model.vertices, c.pose)
            bottoms.append(X[np.argsort(X @ -up_cam)[:20]].mean(axis=0))  # lowest points: tyres
        bottoms = np.array(bottoms)
        A = np.c_[bottoms[:, 0], bottoms[:, 2], np.ones(len(bottoms))]
        coef, *_ = np.linalg.lstsq(A, bottoms[:, 1], rcond=None)
        resid = bottoms[:, 1] - A @ coef
        assert np.max(np.abs(resid)) < 0.3, f"{stem}: cars not on one plane (residuals {resid.round(2)})"
        planes.append(coef)
    planes = np.array(planes)
    assert np.all(planes[:, 2] > 0), "road must lie below the camera (camera y is down)"
    assert np.std(planes[:, 1]) < 0.02 and np.std(planes[:, 2]) < 0.1, f"road planes disagree: {planes}"
    assert 0.1 < np.median(planes[:, 1]) < 0.25  # the road rises in y (drops in the image) with distance
