"""SMPL-X -> body asset conversion (augment.human.smplx_adapter) on a synthetic SMPL-X-like model.

The fake model has SMPL-X's 55 joints, kinematic tree and vertex count (so the standard face-keypoint
vertex ids exist), T-pose joints at human-like positions, vertex clusters along each bone with known
skinning weights, and a joint regressor whose vertices ride on the joint's parent bone (so regressed
keypoints equal the posed joints exactly).
"""

from __future__ import annotations

import datetime
import pickle

import numpy as np
import pytest

from augment.human.smplx_adapter import (
    SMPLX_FACE_VERTICES,
    SMPLX_JOINTS,
    SMPLX_PARENTS,
    SMPLXModelError,
    build_smplx_asset,
    load_smplx_arrays,
)

V_SMPLX = 10475
J = len(SMPLX_JOINTS)


def _joint_positions() -> np.ndarray:
    """(55, 3) T-pose joints (x = the body's left, y = up, z = forward, metres), left side first."""
    left = {
        "hip": (0.09, -0.08, 0.0),
        "knee": (0.10, -0.48, 0.0),
        "ankle": (0.10, -0.88, -0.03),
        "foot": (0.11, -0.93, 0.10),
        "collar": (0.07, 0.44, 0.0),
        "shoulder": (0.17, 0.45, -0.01),
        "elbow": (0.43, 0.45, -0.01),
        "wrist": (0.68, 0.45, -0.01),
        "eye_smplhf": (0.03, 0.68, 0.08),
    }
    mid = {
        "pelvis": (0, 0, 0),
        "spine1": (0, 0.10, -0.01),
        "spine2": (0, 0.23, -0.01),
        "spine3": (0, 0.30, 0),
        "neck": (0, 0.52, -0.01),
        "head": (0, 0.62, 0.02),
        "jaw": (0, 0.60, 0.05),
    }
    finger_z = {"index": 0.025, "middle": 0.005, "ring": -0.015, "pinky": -0.035}
    pos = np.zeros((J, 3))
    for i, name in enumerate(SMPLX_JOINTS):
        if name in mid:
            pos[i] = mid[name]
            continue
        side, rest = name.split("_", 1)
        sgn = 1.0 if side == "left" else -1.0
        if rest in left:
            p = np.array(left[rest])
        elif rest.startswith("thumb"):
            k = int(rest[-1])
            p = np.array([0.70 + 0.025 * k, 0.44, 0.04 + 0.01 * k])
        else:
            k = int(rest[-1])
            p = np.array([0.74 + 0.025 * k, 0.45, finger_z[rest[:-1]]])
        pos[i] = p * [sgn, 1.0, 1.0]
    return pos


def fake_smplx(rng: np.random.Generator, n_shape: int = 20) -> dict[str, np.ndarray]:
    """An SMPL-X-like model dict (the keys of SMPLX_NEUTRAL.npz that the adapter reads)."""
    joints = _joint_positions()
    parents = np.array(SMPLX_PARENTS)
    children = {j: [c for c in range(J) if parents[c] == j] for j in range(J)}
    owner = np.arange(V_SMPLX) % J  # cluster (bone) of each vertex
    head = SMPLX_JOINTS.index("head")
    face_pos = {
        "nose": (0, 0.66, 0.11),
        "left_eye": (0.03, 0.69, 0.09),
        "right_eye": (-0.03, 0.69, 0.09),
        "left_ear": (0.075, 0.67, 0.0),
        "right_ear": (-0.075, 0.67, 0.0),
    }
    v = np.zeros((V_SMPLX, 3))
    for j in range(J):
        ids = np.nonzero(owner == j)[0]
        a = joints[j]
        b = joints[children[j]].mean(0) if children[j] else a + 0.3 * (a - joints[max(parents[j], 0)])
        t = rng.uniform(0.15, 0.85, len(ids))[:, None]
        radius = 0.10 if j in (0, 3, 6, 9) else 0.03
        v[ids] = a + t * (b - a) + rng.normal(0.0, radius, (len(ids), 3))
    for name, vid in SMPLX_FACE_VERTICES.items():
        owner[vid] = head
        v[vid] = face_pos[name]
    # Joint regressor: 4 vertices around each joint (their mean is the joint), riding on the parent bone.
    J_reg = np.zeros((J, V_SMPLX))
    taken = set(SMPLX_FACE_VERTICES.values())
    free = [i for i in range(V_SMPLX) if i not in taken]
    d = 0.01
    for j in range(J):
        ids = free[4 * j : 4 * j + 4]
        v[ids] = joints[j] + np.array([[d, 0, 0], [-d, 0, 0], [0, 0, d], [0, 0, -d]])
        owner[ids] = max(parents[j], 0)
        J_reg[j, ids] = 0.25
    # Skinning: 0.8 own bone, 0.15 its parent, 0.05 its grandparent (the root's stay on the root).
    weights = np.zeros((V_SMPLX, J))
    for i in range(V_SMPLX):
        o = owner[i]
        p = max(parents[o], 0)
        g = max(parents[p], 0)
        weights[i, o] += 0.8
        weights[i, p] += 0.15
        weights[i, g] += 0.05
    reg_ids = np.nonzero(J_reg.sum(0))[0]
    weights[reg_ids] = 0.0
    weights[reg_ids, owner[reg_ids]] = 1.0
    for vid in SMPLX_FACE_VERTICES.values():
        weights[vid] = 0.0
        weights[vid, head] = 1.0
    # Faces: random triangles inside each cluster.
    faces = []
    for j in range(J):
        ids = np.nonzero(owner == j)[0]
        faces.append(ids[rng.integers(0, len(ids), (2 * len(ids), 3))])
    faces = np.concatenate(faces)
    shapedirs = rng.normal(0.0, 0.005, (V_SMPLX, 3, n_shape))
    shapedirs[:, 1, 0] = 0.03 * v[:, 1]  # component 0 scales the height
    kintree = np.stack([np.where(parents < 0, 4294967295, parents), np.arange(J)]).astype(np.uint32)
    return {
        "v_template": v,
        "f": faces.astype(np.uint32),
        "shapedirs": shapedirs,
        "J_regressor": J_reg,
        "kintree_table": kintree,
        "weights": weights,
        "posedirs": np.zeros((V_SMPLX, 3, 4)),
    }


@pytest.fixture(scope="module")
def fake(tmp_path_factory):
    d = fake_smplx(np.random.default_rng(0))
    root = tmp_path_factory.mktemp("smplx")
    path = root / "SMPLX_NEUTRAL.npz"
    np.savez(path, **d)
    return d, path


@pytest.fixture(scope="module")
def body(fake, tmp_path_factory):
    from augment.human.body import BodyModel

    _, path = fake
    out = build_smplx_asset(path, tmp_path_factory.mktemp("asset") / "smplx_body.npz", verbose=False)
    return BodyModel(out)


def test_converted_asset_loads_with_anny_names(body, fake):
    d, _ = fake
    assert body.num_bones == J and len(body.rest_vertices) == V_SMPLX
    for name in (
        "root",
        "spine04",
        "spine03",
        "spine01",
        "neck01",
        "head",
        "upperarm01.L",
        "lowerarm01.R",
        "wrist.L",
        "finger3-1.R",
        "upperleg01.L",
        "lowerleg01.R",
        "foot.L",
        "clavicle.R",
        "eye.L",
    ):
        body.bone(name)
    assert body.bone("lowerarm01.L") == SMPLX_JOINTS.index("left_elbow")
    assert body.parents[body.bone("finger3-1.L")] == body.bone("wrist.L")
    np.testing.assert_allclose(body.rest_heads, d["J_regressor"] @ d["v_template"], atol=1e-6)
    # Regions: hands skin, feet shoes, eyes on the eye bones; the shape basis covers vertices and heads.
    hand = body.bone_vertices(("wrist", "finger"), 0.8)
    assert np.all(body.vertex_region[hand] == 0)
    assert set(np.unique(body.vertex_region[body.bone_vertices(("foot", "toes"), 0.8)])) == {4}
    assert body.shape_basis.shape == (10, V_SMPLX + J, 3)
    v, h = body.shaped(np.eye(body.num_shape)[0])
    assert np.ptp(v[:, 1]) > np.ptp(body.rest_vertices[:, 1]) * 1.02
    np.testing.assert_allclose(h - body.rest_heads, d["J_regressor"] @ (v - body.rest_vertices), atol=1e-6)
    # Fallback UVs: every face's corners in [0, 1], on texels of the face's own region.
    uvc = body.uv[body.face_uv]  # (F, 3, 2)
    assert uvc.min() >= 0.0 and uvc.max() <= 1.0
    T = body.uv_region.shape[0]
    cent = uvc.mean(1)
    texel = body.uv_region[
        np.clip(((1 - cent[:, 1]) * T).astype(int), 0, T - 1), np.clip((cent[:, 0] * T).astype(int), 0, T - 1)
    ]
    assert np.mean(texel == body.face_region) == 1.0


def test_rest_keypoints_and_posed_keypoints_follow_the_joints(body, fake):
    from augment.human.body import rotvec_to_matrix

    d, _ = fake
    posed = body.pose(body.identity_pose())
    assert np.abs(posed.vertices - body.rest_vertices).max() < 1e-9
    kp = posed.keypoints
    v = d["v_template"]
    for k, name in enumerate(("nose", "left_eye", "right_eye", "left_ear", "right_ear")):
        np.testing.assert_allclose(kp[k], v[SMPLX_FACE_VERTICES[name]], atol=1e-6)
    joints = (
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
    np.testing.assert_allclose(kp[5:], body.rest_heads[[SMPLX_JOINTS.index(j) for j in joints]], atol=1e-6)
    assert kp[0, 1] > kp[5, 1] > kp[11, 1] > kp[13, 1] > kp[15, 1] and kp[5, 0] > 0 > kp[6, 0]
    # Posed: the regressor's vertices ride on the parent bones, so keypoints are the posed joints exactly;
    # the nose turns with the head about the head joint.
    D = body.identity_pose()
    D[body.bone("head")] = rotvec_to_matrix([0.0, 0.5, 0.0])
    D[body.bone("upperarm01.L")] = rotvec_to_matrix([0.0, 0.0, -1.2])
    D[body.bone("lowerleg01.R")] = rotvec_to_matrix([0.8, 0.0, 0.0])
    posed = body.pose(D, translation=np.array([0.3, 0.0, -0.2]))
    np.testing.assert_allclose(posed.keypoints[5:], posed.joints[[SMPLX_JOINTS.index(j) for j in joints]], atol=1e-9)
    hj = body.bone("head")
    nose = posed.world_rotations[hj] @ (v[SMPLX_FACE_VERTICES["nose"]] - body.rest_heads[hj]) + posed.joints[hj]
    np.testing.assert_allclose(posed.keypoints[0], nose, atol=1e-6)


def test_elbow_rotation_moves_exactly_the_forearm_side(body, fake):
    """LBS of one joint rotation against the fake model's dense weights, computed independently."""
    from augment.human.body import rotvec_to_matrix

    d, _ = fake
    e = SMPLX_JOINTS.index("left_elbow")
    sub = {e}
    for j in range(J):  # joints listed after their parents
        if SMPLX_PARENTS[j] in sub:
            sub.add(j)
    R = rotvec_to_matrix([0.0, -np.pi / 2, 0.0])
    D = body.identity_pose()
    D[body.bone("lowerarm01.L")] = R
    posed = body.pose(D)
    v, c = d["v_template"], body.rest_heads[e]
    s = d["weights"][:, sorted(sub)].sum(1)[:, None]
    expect = (1 - s) * v + s * ((v - c) @ R.T + c)
    np.testing.assert_allclose(posed.vertices, expect, atol=1e-5)
    moved = np.linalg.norm(posed.vertices - body.rest_vertices, axis=1) > 1e-9  # the asset stores float32
    assert np.array_equal(moved, s[:, 0] > 0)
    assert 0 < moved.sum() < V_SMPLX // 2  # the fake hand has 17 bone clusters of the 55
    # The left hand swings forwards (+z) about the elbow; nothing on the right side moves.
    w = SMPLX_JOINTS.index("left_wrist")
    np.testing.assert_allclose(posed.joints[w], c + R @ (body.rest_heads[w] - c), atol=1e-9)
    assert posed.joints[w, 2] > c[2] + 0.2
    assert not moved[v[:, 0] < -0.05].any()


def test_top_k_keeps_the_largest_weights(fake, tmp_path):
    from augment.human.body import BodyModel

    d, path = fake
    b = BodyModel(build_smplx_asset(path, tmp_path / "k2.npz", top_k=2, verbose=False))
    i = np.nonzero((d["weights"] > 0).sum(1) == 3)[0][0]
    assert sorted(b.skin_weights[i].round(4).tolist()) == [round(0.15 / 0.95, 4), round(0.8 / 0.95, 4)]
    assert d["weights"][i, b.skin_indices[i]].min() >= 0.15


def test_motion_frames_and_smpl_import_pose_the_smplx_body(body):
    from augment.human.body import rotvec_to_matrix
    from augment.human.motion import SMPL_TO_BODY, Keyframe, frame_rotations, sample_motion, smpl_to_rotations

    rng = np.random.default_rng(1)
    for name in ("get_in", "get_out", "place_luggage", "repair_engine"):
        s = sample_motion(name, rng, body.num_shape)
        _, heads = body.shaped(s.betas)
        posed = body.pose(frame_rotations(body, s.frame, s.primary, heads), s.betas)
        assert np.isfinite(posed.vertices).all() and np.isfinite(posed.keypoints).all()
    # The torso bend is spread over the three spine bones SMPL-X has; the T-pose arm hangs as asked with
    # the elbow flexed by the keyframe's angle, the forearm forwards.
    k = Keyframe(0.0, torso_pitch=30.0, primary_flex=20.0, primary_abd=10.0, primary_elbow=70.0)
    D = frame_rotations(body, k, "L", body.rest_heads)
    W, p = body.forward_kinematics(D, body.rest_heads)
    np.testing.assert_allclose(W[body.bone("spine01")], rotvec_to_matrix([np.deg2rad(30.0), 0, 0]), atol=1e-9)
    S, E, H = (p[body.bone(n)] for n in ("upperarm01.L", "lowerarm01.L", "wrist.L"))
    u, f = (E - S) / np.linalg.norm(E - S), (H - E) / np.linalg.norm(H - E)
    fl, ab = np.deg2rad(20.0), np.deg2rad(10.0)
    want = np.array([np.sin(ab) * np.cos(fl), -np.cos(ab) * np.cos(fl), np.sin(fl)])
    np.testing.assert_allclose(W[body.bone("spine01")].T @ u, want, atol=1e-6)
    assert np.degrees(np.arccos(u @ f)) == pytest.approx(70.0, abs=1e-6)
    assert (W[body.bone("spine01")].T @ f)[2] > u[2] + 0.5  # bent towards the front
    # SMPL import: the SMPL-X body rests in SMPL's T-pose, so SMPL's rotations pass through unchanged.
    pose = np.random.default_rng(2).normal(0.0, 0.3, (3, 72))
    out = smpl_to_rotations(body, pose)
    R = rotvec_to_matrix(pose.reshape(3, 24, 3))
    for s_idx, name in SMPL_TO_BODY.items():
        if s_idx:
            np.testing.assert_allclose(out[:, body.bone(name)], R[:, s_idx], atol=1e-9)
    assert np.isfinite(body.pose(out[0]).vertices).all()


def test_pkl_and_vt_ft_are_read(fake, tmp_path):
    from augment.human.body import BodyModel

    d, _ = fake
    dd = dict(d)
    v = d["v_template"]
    dd["vt"] = ((v[:, :2] - v[:, :2].min(0)) / np.ptp(v[:, :2], axis=0) * 0.9 + 0.05).astype(np.float64)
    dd["ft"] = d["f"].copy()
    pkl = tmp_path / "SMPLX_NEUTRAL.pkl"
    with open(pkl, "wb") as fh:
        pickle.dump(dd, fh)
    b = BodyModel(build_smplx_asset(pkl, tmp_path / "from_pkl.npz", verbose=False))
    np.testing.assert_allclose(b.uv, dd["vt"], atol=1e-6)
    assert np.array_equal(b.face_uv, dd["ft"].astype(np.int64))
    assert b.uv_region.shape == (512, 512) and len(np.unique(b.uv_region)) >= 3


def test_bad_input_names_file_and_key(fake, tmp_path):
    d, _ = fake
    bad = tmp_path / "no_weights.npz"
    np.savez(bad, **{k: a for k, a in d.items() if k != "weights"})
    with pytest.raises(SMPLXModelError, match=r"no_weights\.npz.*'weights'"):
        build_smplx_asset(bad, tmp_path / "x.npz", verbose=False)
    smpl = tmp_path / "smpl_like.npz"
    np.savez(smpl, **{**d, "J_regressor": d["J_regressor"][:24]})
    with pytest.raises(SMPLXModelError, match=r"smpl_like\.npz.*'J_regressor'.*\(55, 10475\)"):
        load_smplx_arrays(smpl)
    tree = tmp_path / "tree.npz"
    kt = d["kintree_table"].copy()
    kt[0, 18] = 13
    np.savez(tree, **{**d, "kintree_table": kt})
    with pytest.raises(SMPLXModelError, match=r"tree\.npz.*kintree_table.*left_elbow"):
        build_smplx_asset(tree, tmp_path / "x.npz", verbose=False)
    evil = tmp_path / "evil.pkl"
    with open(evil, "wb") as fh:
        pickle.dump({**d, "date": datetime.date(2020, 1, 1)}, fh)
    with pytest.raises(SMPLXModelError, match=r"evil\.pkl: refused to unpickle.*datetime"):
        load_smplx_arrays(evil)
    small = tmp_path / "small.npz"
    keep = np.arange(5000)
    np.savez(
        small,
        **{
            **d,
            "v_template": d["v_template"][keep],
            "weights": d["weights"][keep],
            "J_regressor": d["J_regressor"][:, keep],
            "shapedirs": d["shapedirs"][keep],
            "f": d["f"][np.all(d["f"] < 5000, axis=1)],
        },
    )
    with pytest.raises(SMPLXModelError, match=r"small\.npz: keypoint 'nose' is vertex 9120"):
        build_smplx_asset(small, tmp_path / "x.npz", verbose=False)
    assert not (tmp_path / "x.npz").exists()


def test_cli_build_and_body_selection(fake, tmp_path, monkeypatch, capsys):
    from augment.human.asset import default_asset_path, ensure_asset, main
    from augment.human.body import BodyModel

    _, path = fake
    monkeypatch.delenv("VUSNET_HUMAN_ASSET", raising=False)
    monkeypatch.setenv("VUSNET_OUTPUTS", str(tmp_path))
    monkeypatch.setenv("VUSNET_HUMAN_BODY", "smplx")
    target = tmp_path / "cache" / "human" / "smplx_body.npz"
    assert default_asset_path() == target
    assert default_asset_path("anny") == tmp_path / "cache" / "human" / "anny_body.npz"
    with pytest.raises(FileNotFoundError, match="source=smplx"):
        ensure_asset()
    main(["build", "source=smplx", f"model_path={path}"])
    assert target.is_file()
    main(["build", "source=smplx", f"model_path={path}"])
    assert "is current" in capsys.readouterr().out
    assert BodyModel().path == target and BodyModel().num_bones == J
    with pytest.raises(SystemExit, match="model_path"):
        main(["build", "source=smplx"])
    with pytest.raises(SystemExit, match=r"nope\.npz: SMPL-X model file not found"):
        main(["build", "source=smplx", f"model_path={tmp_path / 'nope.npz'}", "force=true"])
    monkeypatch.setenv("VUSNET_HUMAN_BODY", "mannequin")
    with pytest.raises(ValueError, match="mannequin"):
        default_asset_path()
