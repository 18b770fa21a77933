"""Body model (numpy LBS of the exported anny asset), motions, IK and the SMPL importer."""

from __future__ import annotations

import importlib.util
import pickle

import numpy as np
import pytest


def test_rest_pose_skins_to_rest(body):
    posed = body.pose(body.identity_pose())
    assert np.abs(posed.vertices - body.rest_vertices).max() < 1e-9
    kp = posed.keypoints
    # COCO order, body frame x = left, y = up: nose above the shoulders above the hips above the ankles.
    assert kp[0, 1] > kp[5, 1] > kp[11, 1] > kp[13, 1] > kp[15, 1]
    assert kp[5, 0] > 0 > kp[6, 0]  # left shoulder on the body's left (+x)
    assert kp[0, 2] > kp[11:13, 2].mean()  # the nose is in front (+z)
    stature = body.rest_vertices[:, 1].ptp() if hasattr(np.ndarray, "ptp") else np.ptp(body.rest_vertices[:, 1])
    assert 1.55 < stature < 1.95


def test_shape_components_change_stature(body):
    heights = []
    for b in (-1.5, 0.0, 1.5):
        betas = np.zeros(body.num_shape)
        betas[0] = b
        v, _ = body.shaped(betas)
        heights.append(np.ptp(v[:, 1]))
    assert np.ptp(heights) > 0.05  # the first component varies the body noticeably


def test_rigid_rotation_of_root_is_rigid(body):
    from augment.human.body import rotvec_to_matrix

    D = body.identity_pose()
    D[0] = rotvec_to_matrix(np.array([0.0, 0.7, 0.0]))
    posed = body.pose(D, translation=np.array([1.0, 0.0, 2.0]))
    h0 = body.rest_heads[0]
    expect = (body.rest_vertices - h0) @ D[0].T + h0 + [1.0, 0.0, 2.0]
    assert np.abs(posed.vertices - expect).max() < 1e-9


@pytest.mark.slow
def test_skinning_matches_anny(body):
    """The exported asset + numpy LBS reproduce anny's own posed vertices and keypoints."""
    if importlib.util.find_spec("anny") is None:
        pytest.skip("the 'anny' package is not installed")
    import roma
    import torch

    from augment.human.asset import _ANNY_TO_BODY as A
    from augment.human.asset import _import_anny

    anny = _import_anny()
    m = anny.Anny()
    torch.manual_seed(0)
    J = m.bone_count
    pose = torch.eye(4, dtype=torch.float64).repeat(1, J, 1, 1)
    pose[..., :3, :3] = roma.rotvec_to_rotmat(torch.randn(1, J, 3, dtype=torch.float64) * 0.3)
    with torch.no_grad():
        out = m(pose_parameters=pose, phenotype_kwargs={k: torch.full((1,), 0.6) for k in m.phenotype_labels})
        kp_ref = anny.KeypointsRegressor.coco(m)(out)[0, :17].numpy() @ A.T
    T = (out["bone_poses"][0] @ torch.linalg.inv(out["rest_bone_poses"][0])).numpy()
    heads = out["rest_bone_heads"][0].numpy() @ A.T
    rest = out["rest_vertices"][0].numpy() @ A.T
    W = np.einsum("ab,jbc,dc->jad", A, T[:, :3, :3], A)
    p = np.einsum("jab,jb->ja", W, heads) + T[:, :3, 3] @ A.T
    mine = body.skin(rest, heads, W, p)
    ref = out["vertices"][0].numpy() @ A.T
    err = np.linalg.norm(mine - ref, axis=1)
    assert err.max() < 0.01 and err.mean() < 1e-3  # top-k weight truncation only
    assert np.abs(body.keypoints(mine) - kp_ref).max() < 0.005


def test_two_bone_ik_reaches_and_clamps(body):
    from augment.human.placement import two_bone_ik

    h = body.rest_heads
    S = h[body.bone("upperarm01.R")]
    for offset in ([-0.2, -0.2, 0.4], [-0.3, 0.2, 0.3], [0.1, -0.4, 0.3]):
        tgt = S + np.array(offset)
        D = two_bone_ik(body, body.identity_pose(), h, "R", tgt, np.array([-0.6, -1.0, -0.4]))
        W, p = body.forward_kinematics(D, h)
        assert np.linalg.norm(body.palm("R", h, W, p) - tgt) < 1e-3
    far = S + np.array([-2.0, 0.0, 0.0])
    D = two_bone_ik(body, body.identity_pose(), h, "R", far, np.array([0.0, -1.0, 0.0]))
    W, p = body.forward_kinematics(D, h)
    assert np.linalg.norm(body.palm("R", h, W, p) - far) > 1.0  # unreachable stays unreached (caller rejects)


def test_keyframe_angles_are_realised(body):
    from augment.human.motion import Keyframe, frame_rotations

    k = Keyframe(0.0, primary_elbow=90, primary_flex=0, primary_abd=0, lead_hip=40, lead_knee=60)
    h = body.rest_heads
    W, p = body.forward_kinematics(frame_rotations(body, k, "L", h), h)
    S, E, Wr = (p[body.bone(n)] for n in ("upperarm01.L", "lowerarm01.L", "wrist.L"))
    u, f = E - S, Wr - E
    assert np.degrees(np.arccos(u @ f / np.linalg.norm(u) / np.linalg.norm(f))) == pytest.approx(90, abs=1)
    assert f[2] > 0.9 * np.linalg.norm(f)  # the forearm points forwards
    Hh, Kn = p[body.bone("upperleg01.L")], p[body.bone("lowerleg01.L")]
    thigh, rest = Kn - Hh, h[body.bone("lowerleg01.L")] - h[body.bone("upperleg01.L")]
    pitch = np.degrees(np.arctan2(thigh[2], -thigh[1]) - np.arctan2(rest[2], -rest[1]))
    assert pitch == pytest.approx(40, abs=2)  # the thigh swings 40 degrees forwards from rest


def test_motion_sampling_is_deterministic_and_varied(body):
    from augment.human.motion import MOTIONS, sample_motion

    for name in MOTIONS:
        a = sample_motion(name, np.random.default_rng(3), body.num_shape)
        b = sample_motion(name, np.random.default_rng(3), body.num_shape)
        assert a.phase == b.phase and a.primary == b.primary and np.array_equal(a.betas, b.betas)
    phases = [sample_motion("get_in", np.random.default_rng(s), body.num_shape).phase for s in range(20)]
    sides = {sample_motion("get_in", np.random.default_rng(s), body.num_shape).primary for s in range(20)}
    assert np.ptp(phases) > 0.5 and sides == {"L", "R"}
    rev = MOTIONS["remove_luggage"].at(0.0)
    fwd = MOTIONS["place_luggage"].at(1.0)
    assert rev.secondary_flex == fwd.secondary_flex  # remove_luggage plays place_luggage backwards


def test_smpl_import(body, tmp_path):
    from augment.human.motion import load_smpl_sequence, smpl_to_rotations

    pose = np.zeros((3, 72))
    pose[1, 18 * 3 + 1] = -1.2  # left elbow (SMPL joint 18) bent about y
    np.savez(tmp_path / "seq.npz", pose=pose)
    seq = load_smpl_sequence(tmp_path / "seq.npz")
    assert seq.shape == (3, 72)
    R = smpl_to_rotations(body, seq)
    h = body.rest_heads
    W, p = body.forward_kinematics(R[0], h)
    for side, sgn in (("L", 1.0), ("R", -1.0)):
        u = p[body.bone(f"lowerarm01.{side}")] - p[body.bone(f"upperarm01.{side}")]
        f = p[body.bone(f"wrist.{side}")] - p[body.bone(f"lowerarm01.{side}")]
        # SMPL's zero pose is the T-pose: both arm segments horizontal, pointing outwards.
        assert u[0] * sgn > 0.99 * np.linalg.norm(u) and f[0] * sgn > 0.99 * np.linalg.norm(f)
    W, p = body.forward_kinematics(R[1], h)
    f = p[body.bone("wrist.L")] - p[body.bone("lowerarm01.L")]
    assert f[2] > 0.8 * np.linalg.norm(f)  # -1.2 rad about y turns the left forearm forwards (+z)
    vibe = {1: {"pose": pose, "betas": np.zeros((3, 10))}}
    with open(tmp_path / "vibe.pkl", "wb") as fh:
        pickle.dump(vibe, fh)
    assert load_smpl_sequence(tmp_path / "vibe.pkl").shape == (3, 72)
    with open(tmp_path / "evil.pkl", "wb") as fh:
        pickle.dump({"pose": pose, "x": pickle.Unpickler}, fh)
    with pytest.raises(pickle.UnpicklingError):
        load_smpl_sequence(tmp_path / "evil.pkl")
    np.savez(tmp_path / "bad.npz", pose=np.zeros((3, 10)))
    with pytest.raises(ValueError, match="bad.npz.*pose"):
        load_smpl_sequence(tmp_path / "bad.npz")


def test_texture_regions(body):
    from augment.human.asset import REGION_INDEX
    from augment.human.texture import sample_texture

    t1, d1 = sample_texture(body, np.random.default_rng(0), 128)
    t2, _ = sample_texture(body, np.random.default_rng(0), 128)
    assert t1.shape == (128, 128, 3) and np.array_equal(t1, t2) and t1.min() >= 0 and t1.max() <= 1
    import cv2

    region = cv2.resize(body.uv_region, (128, 128), interpolation=cv2.INTER_NEAREST)
    skin = t1[region == REGION_INDEX["skin"]]
    assert np.ptp(skin, axis=0).max() < 1e-6  # one skin tone
    assert (region == REGION_INDEX["hair"]).any() and (region == REGION_INDEX["upper"]).any()
