import numpy as np
import pytest

from augment import camera as cam
from augment.raster import Raster, interpolate, rasterize
from tests.conftest import spread
from vusnet.bench.raster import focus_intrinsics
from vusnet.bench.raycast_reference import raycast


@pytest.mark.slow
def test_matches_brute_force_ray_casting_on_real_models(real_instances):
    """Depth within 1e-4 relative on >= 99.9% of covered pixels, coverage mismatch <= 0.1% (issue figures)."""
    W, H = 160, 128
    for model, pose in spread(real_instances, 6):
        X = cam.model_to_camera(model.vertices, pose)
        K = focus_intrinsics(X, (W, H))
        r = rasterize(X, model.faces, K, H, W)
        ref_depth, ref_face = raycast(X, model.faces, K, H, W)
        cov, ref_cov = r.face_id >= 0, ref_face >= 0
        mismatch = np.mean(cov != ref_cov)
        both = cov & ref_cov
        rel = np.abs(r.depth[both] - ref_depth[both]) / ref_depth[both]
        frac_ok = np.mean(rel <= 1e-4)
        assert ref_cov.sum() > 0.2 * W * H, "the car should fill the test image"
        assert mismatch <= 1e-3, f"{model.name}: coverage mismatch {mismatch:.5f}"
        assert frac_ok >= 0.999, f"{model.name}: depth ok on {frac_ok:.5f} of pixels"


def test_single_triangle_depth_bary_and_backface():
    K = cam.intrinsics(100.0, 100.0, 50.0, 50.0)
    V = np.array([[-1.0, -1.0, 5.0], [1.0, -1.0, 5.0], [0.0, 1.0, 10.0]])
    r = rasterize(V, np.array([[0, 1, 2]]), K, 100, 100)
    m = r.face_id == 0
    assert m.sum() > 500
    # Attributes interpolated with the barycentrics reproduce the 3D hit point on each pixel's ray.
    P = interpolate(r, V, np.array([[0, 1, 2]]))
    rows, cols = np.nonzero(m)
    uv, z = cam.project(P, K)
    np.testing.assert_allclose(uv, np.c_[cols, rows], atol=1e-6)
    np.testing.assert_allclose(z, r.depth[m], rtol=1e-6)
    # Normal (v1-v0) x (v2-v0) = (0, -10, 4): away from the camera (n . v0 > 0) -> back face.
    assert r.backface[m].all()
    r2 = rasterize(V, np.array([[0, 2, 1]]), K, 100, 100)
    assert not r2.backface[r2.face_id == 0].any()


def test_triangle_crossing_the_near_plane_is_clipped_not_dropped():
    K = cam.intrinsics(100.0, 100.0, 50.0, 50.0)
    # A floor triangle from behind the camera to 10 m ahead, 1.5 m below.
    V = np.array([[-3.0, 1.5, -2.0], [3.0, 1.5, -2.0], [0.0, 1.5, 10.0]])
    r = rasterize(V, np.array([[0, 1, 2]]), K, 100, 100, near=0.5)
    ref_depth, ref_face = raycast(V, np.array([[0, 1, 2]]), K, 100, 100, near=0.5)
    assert (r.face_id >= 0).sum() > 1000
    # Only pixel centres lying exactly on an edge may differ (tie-breaking of the two methods).
    assert np.sum((r.face_id >= 0) != (ref_face >= 0)) <= 5
    cov = (r.face_id >= 0) & (ref_face >= 0)
    np.testing.assert_allclose(r.depth[cov], ref_depth[cov], rtol=1e-5)
    assert r.depth[cov].min() >= 0.5
    # Entirely behind the camera: nothing.
    r3 = rasterize(V * np.array([1, 1, 0]) - [0, 0, 1.0], np.array([[0, 1, 2]]), K, 100, 100)
    assert (r3.face_id < 0).all()


def test_degenerate_and_offscreen_faces_are_safe():
    K = cam.intrinsics(100.0, 100.0, 50.0, 50.0)
    V = np.array(
        [
            [0.0, 0.0, 5.0],
            [1.0, 0.0, 5.0],
            [2.0, 0.0, 5.0],  # collinear
            [100.0, 100.0, 5.0],
            [101.0, 100.0, 5.0],
            [100.0, 101.0, 5.0],  # off screen
            [-50.0, -50.0, 4.0],
            [50.0, -50.0, 4.0],
            [0.0, 50.0, 4.0],
        ]
    )  # larger than the image
    F = np.array([[0, 1, 2], [0, 0, 0], [3, 4, 5], [6, 7, 8]])
    r = rasterize(V, F, K, 100, 100)
    assert set(np.unique(r.face_id)) == {3}
    np.testing.assert_allclose(r.depth, 4.0, rtol=1e-6)
    with pytest.raises(ValueError, match="out of range"):
        rasterize(V, np.array([[0, 1, 9]]), K, 10, 10)


def test_several_meshes_share_one_depth_buffer(real_instances):
    (m1, p1), (m2, _) = real_instances[:2]
    p2 = p1.copy()
    p2[3] += 1.0
    p2[5] += 3.0  # the second car behind and to the right of the first
    K = cam.scale_intrinsics(cam.APOLLO_CAMERA_5, cam.APOLLO_IMAGE_SIZE, (423, 339))
    X1, X2 = cam.model_to_camera(m1.vertices, p1), cam.model_to_camera(m2.vertices, p2)
    scene = Raster.empty(339, 423)
    depth_before = scene.depth
    rasterize(X1, m1.faces, K, 0, 0, out=scene, mesh_id=0)
    rasterize(X2, m2.faces, K, 0, 0, out=scene, mesh_id=1)
    assert scene.depth is depth_before  # drawn in place
    a = rasterize(X1, m1.faces, K, 339, 423)
    b = rasterize(X2, m2.faces, K, 339, 423)
    np.testing.assert_array_equal(scene.depth, np.minimum(a.depth, b.depth))
    expect_id = np.where(a.depth <= b.depth, 0, 1)
    covered = np.isfinite(scene.depth)
    np.testing.assert_array_equal(scene.mesh_id[covered], expect_id[covered])
    assert (scene.mesh_id == 1).sum() > 0 and (scene.mesh_id == 0).sum() > 0
