"""VHI synthesis on a real ApolloCar3D model posed with real poses (../shared) and a hand-made part fixture.

Checks the issue's done-when list: keypoints project onto the rendered body, feet within 5 cm of the
ground, the hand within 5 cm of its target on the part, no car-human interpenetration beyond tolerance,
same seed -> same sample.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

FIXTURE = Path(__file__).parent / "fixtures" / "human_parts_xiandai-suonata.json"
CASES = [
    ("door_fl", "get_in", 0),
    ("door_fl", "get_out", 1),
    ("trunk", "place_luggage", 2),
    ("trunk", "remove_luggage", 2),
    ("bonnet", "repair_engine", 3),
]


@pytest.fixture(scope="module")
def scene_parts(apollo_shared):
    from augment.parts import load_parts
    from datamodules.apollocar3d import load_car_model

    model = load_car_model(apollo_shared / "car_models_json" / "xiandai-suonata.json")
    return model, load_parts(FIXTURE, len(model.faces))


def _pose(apollo_shared, i):
    from augment.camera import pose_to_rt, rt_to_pose
    from augment.human.body import rotvec_to_matrix
    from datamodules.apollocar3d import load_car_poses

    # Real poses: cars 11-15 m ahead, seen from behind-left / behind-right; and one seen from the front
    # (a real pose turned by pi about the car's own up axis: still a real position and tilt).
    files = [
        ("180116_053953097_Camera_5.json", 9),
        ("180116_053947113_Camera_5.json", 43),
        ("180116_053949115_Camera_5.json", 2),
        ("180116_053947113_Camera_5.json", 43),
    ]
    f, cid = files[i]
    pose = next(c.pose for c in load_car_poses(apollo_shared / "car_poses" / f) if c.car_id == cid).copy()
    if i == 3:
        R, t = pose_to_rt(pose)
        up = R @ np.array([0.0, -1.0, 0.0])  # the fixture's model up (-y) in the camera frame
        pose = rt_to_pose(rotvec_to_matrix(np.pi * up) @ R, t)
    return pose


@pytest.fixture(scope="module")
def samples(body, scene_parts, apollo_shared):
    """One synthesised human per case at ApolloCar3D half resolution, with its scene."""
    from augment.camera import APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, pose_to_rt, scale_intrinsics
    from augment.human.synth import HumanConfig, VehicleInScene, add_human
    from augment.shading import EnvMap
    from vusnet.bench.vhi import render_scene

    model, parts = scene_parts
    W, H = APOLLO_IMAGE_SIZE[0] // 2, APOLLO_IMAGE_SIZE[1] // 2
    K = scale_intrinsics(APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, (W, H))
    env = EnvMap.sky(sun_direction=[0.35, -0.8, -0.45])
    out = []
    for part, motion, pi in CASES:
        pose = _pose(apollo_shared, pi)
        R, t = pose_to_rt(pose)
        angle = np.deg2rad(60.0)
        image, depth, car_mask = render_scene(model, parts, part, angle, pose, K, (W, H), env, np.random.default_rng(0))
        car = VehicleInScene(model.name, model.vertices, model.faces, R, t, parts, annotation_id=7)
        res = add_human(
            image,
            depth,
            K,
            car,
            part,
            angle,
            env,
            np.random.default_rng(11),
            HumanConfig(),
            motion=motion,
            car_mask=car_mask,
            body=body,
        )
        out.append(
            dict(
                part=part,
                motion=motion,
                angle=angle,
                image=image,
                depth=depth,
                car_mask=car_mask,
                K=K,
                car=car,
                res=res,
                env=env,
            )
        )
    return out


def test_interaction_record_and_labels(samples):
    for s in samples:
        r = s["res"]
        assert r.interaction == {"vehicle": 7, "part": s["part"], "label": s["motion"]}
        assert r.keypoints.shape == (17, 3) and set(np.unique(r.keypoints[:, 2])) <= {0.0, 1.0, 2.0}
        if r.person_mask.any():
            ys, xs = np.nonzero(r.person_mask)
            assert r.bbox == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
        # The car's mask loses exactly the car pixels the person/luggage now covers.
        covered = s["car_mask"] & (r.person_mask | r.object_mask)
        assert np.array_equal(r.car_mask, s["car_mask"] & ~covered)
        assert not (r.person_mask & r.object_mask).any()


def test_person_is_drawn_where_visible(samples):
    door = samples[0]["res"]
    assert door.person_mask.sum() > 2000  # a person 11-15 m away at half resolution covers thousands of px
    assert not np.array_equal(door.image, samples[0]["image"])
    # Pixels outside the person, the luggage and the contact-shadow window are untouched.
    x0, y0, w, h = (int(v) for v in door.bbox)
    far = np.ones(door.person_mask.shape, bool)
    far[max(0, y0 - 5) : y0 + int(1.3 * h), max(0, x0 - h) : x0 + w + h] = False
    assert np.array_equal(door.image[far], samples[0]["image"][far])


def test_keypoints_project_onto_rendered_body(samples):
    checked = 0
    for s in samples:
        r = s["res"]
        mask = ndimage.binary_dilation(r.person_mask, iterations=2)
        for x, y, v in r.keypoints:
            if v == 2:
                assert mask[int(round(y)), int(round(x))], f"{s['motion']}: visible keypoint off the body"
                checked += 1
    assert checked >= 17  # at least one fully visible person


def test_keypoints_behind_the_carried_case_are_occluded():
    from augment.human.render import hide_behind_object

    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    cam = np.array([[0.0, 0.0, 5.0], [0.5, 0.0, 5.0], [0.0, 0.1, 5.0]])  # pixels (32, 24), (42, 24), (32, 26)
    labels = np.array([[32.0, 24.0, 2.0], [42.0, 24.0, 2.0], [32.0, 26.0, 1.0]])
    case = np.zeros((48, 64), bool)
    case[20:30, 28:36] = True  # covers the first and the third keypoint
    depth = np.full((48, 64), np.inf, np.float32)
    depth[case] = 4.8  # nearer than the keypoints (z = 5)
    out = hide_behind_object(labels, cam, K, case, depth)
    assert out[:, 2].tolist() == [1.0, 2.0, 1.0] and np.array_equal(out[:, :2], labels[:, :2])
    depth[case] = 5.2  # the case behind the person: the keypoint stays visible
    assert hide_behind_object(labels, cam, K, case, depth)[:, 2].tolist() == [2.0, 2.0, 1.0]
    assert labels[0, 2] == 2.0  # the input is left as it was


def test_occluded_keypoints_are_behind_the_car(samples):
    for s in samples:
        r = s["res"]
        for x, y, v in r.keypoints:
            if v == 1:  # a car surface is nearer than the keypoint there, and the person is not drawn there
                assert np.isfinite(s["depth"][int(round(y)), int(round(x))])


def test_feet_on_the_ground(samples):
    for s in samples:
        pl = s["res"].placement
        up = np.asarray(s["car"].parts.frame["up"])
        h = pl.body.vertices @ up - pl.ground
        assert abs(h.min()) < 0.05, f"{s['motion']}: lowest point {h.min():.3f} m from the ground"
        lug = pl.luggage_vertices
        if lug is not None:
            assert (lug @ up - pl.ground).min() > -0.02


def test_hand_reaches_its_target_on_the_part(samples, body):
    for s in samples:
        pl = s["res"].placement
        assert pl.targets, s["motion"]
        for side, tgt in pl.targets.items():
            assert np.linalg.norm(pl.palms[side] - tgt) < 0.05
            hand = pl.body.vertices[body.hand_vertices(side)]
            assert np.linalg.norm(hand - tgt, axis=1).min() < 0.05
        # The primary target lies on the part or within reach of it (the door edge, lid/lip, engine bay).
        from augment.camera import rotate_about_hinge

        p = s["car"].parts.parts[s["part"]]
        vid = np.unique(s["car"].faces[p.faces])
        opened = rotate_about_hinge(s["car"].vertices[vid], p.hinge.origin, p.hinge.direction, s["angle"])
        closed = s["car"].vertices[vid]
        tgt = pl.targets[pl.sample.primary]
        d = min(np.linalg.norm(opened - tgt, axis=1).min(), np.linalg.norm(closed - tgt, axis=1).min())
        assert d < 0.10, f"{s['motion']}: target {d:.3f} m from the part"


def _solid(vertices, faces, voxel):
    """The closed car's solid at a finer voxel size than the collider's: surface voxels, then every voxel
    with surface on both sides along at least two axes (the car meshes are open, hole filling leaks)."""
    from augment.human.placement import sample_surface

    lo = vertices.min(0) - 2 * voxel
    shape = np.ceil((vertices.max(0) + 2 * voxel - lo) / voxel).astype(int) + 1
    pts, _ = sample_surface(vertices, faces, voxel / 2)
    g = np.zeros(shape, bool)
    i = np.floor((pts - lo) / voxel).astype(int)
    g[i[:, 0], i[:, 1], i[:, 2]] = True
    both = sum((np.cumsum(g, axis=a) > 0) & (np.flip(np.cumsum(np.flip(g, a), axis=a), a) > 0) for a in range(3))
    solid = (both >= 2) | g
    centre = np.floor((vertices.mean(0) - lo) / voxel).astype(int)
    assert solid[tuple(centre)], "the test's solid must contain the car's centre"
    return ndimage.distance_transform_edt(solid) * voxel, lo


def test_no_car_human_interpenetration(samples, body):
    from scipy.spatial import cKDTree

    from augment.camera import rotate_about_hinge
    from augment.human.placement import sample_surface

    car = samples[0]["car"]
    depth, lo = _solid(car.vertices, car.faces, 0.02)
    for s in samples:
        pl = s["res"].placement
        # The grasping hand touches the part; under an opened bonnet or trunk lid both hands may reach in.
        sides = pl.targets if s["part"].startswith("door") else ("L", "R")
        hands = np.concatenate([body.hand_vertices(sd) for sd in sides])
        others = np.setdiff1d(np.arange(len(pl.body.vertices)), hands)
        pts = pl.body.vertices[others]
        i = np.floor((pts - lo) / 0.02).astype(int)
        ok = np.all((i >= 0) & (i < depth.shape), axis=1)
        d = np.zeros(len(pts))
        d[ok] = depth[i[ok, 0], i[ok, 1], i[ok, 2]]
        if s["part"].startswith("door"):
            assert d.max() <= 0.04, f"{s['motion']}: body {d.max():.3f} m inside the car"
        else:  # hands/forearms may reach into the engine bay / boot just under the opened part
            assert np.mean(d > 0.04) < 0.01, f"{s['motion']}: {np.mean(d > 0.04):.3%} of the body inside the car"
        # The opened part, densely sampled (5 mm): no non-hand vertex touches it (the collider keeps a
        # 2 cm clearance on every third vertex; neighbours in between may come a little closer).
        p = car.parts.parts[s["part"]]
        opened = rotate_about_hinge(car.vertices, p.hinge.origin, p.hinge.direction, s["angle"])
        dense, _ = sample_surface(opened, car.faces[p.faces], 0.005)
        dist, _ = cKDTree(dense).query(pts, distance_upper_bound=0.05)  # inf beyond 5 cm
        assert dist.min() > 0.005, f"{s['motion']}: body {dist.min():.3f} m from the opened {s['part']}"


def test_collider_flags_points_inside_the_car(scene_parts):
    from augment.human.placement import CarCollider

    model, parts = scene_parts
    p = parts.parts["door_fl"]
    col = CarCollider(model.vertices, model.faces, p.faces, p.hinge.origin, p.hinge.direction)
    col.set_angle(np.deg2rad(60))
    centre = model.vertices.mean(0)
    outside = centre + np.array([0.0, 0.0, 4.0])
    assert col.penetrating(np.array([centre, outside]), 0.02).tolist() == [True, False]


def test_same_seed_same_sample(samples, body):
    from augment.human.synth import HumanConfig, add_human

    s = samples[2]
    a = add_human(
        s["image"],
        s["depth"],
        s["K"],
        s["car"],
        s["part"],
        s["angle"],
        s["env"],
        np.random.default_rng(5),
        HumanConfig(),
        car_mask=s["car_mask"],
        body=body,
    )
    b = add_human(
        s["image"],
        s["depth"],
        s["K"],
        s["car"],
        s["part"],
        s["angle"],
        s["env"],
        np.random.default_rng(5),
        HumanConfig(),
        car_mask=s["car_mask"],
        body=body,
    )
    c = add_human(
        s["image"],
        s["depth"],
        s["K"],
        s["car"],
        s["part"],
        s["angle"],
        s["env"],
        np.random.default_rng(6),
        HumanConfig(),
        car_mask=s["car_mask"],
        body=body,
    )
    assert np.array_equal(a.image, b.image) and np.array_equal(a.keypoints, b.keypoints)
    assert a.interaction == b.interaction and a.bbox == b.bbox
    assert not np.array_equal(a.image, c.image)


def test_wrong_part_or_motion_is_refused(samples, body):
    from augment.human.synth import add_human

    s = samples[0]
    with pytest.raises(ValueError, match="does not apply to part"):
        add_human(
            s["image"],
            s["depth"],
            s["K"],
            s["car"],
            "door_fl",
            s["angle"],
            None,
            np.random.default_rng(0),
            motion="repair_engine",
            body=body,
        )


# ------------------------------------------------------------------ on-the-fly editing (augment=vus_vhi)
class _Scenes:
    """A scene source over real models + real poses (shaded renders), for AugmentedDataset."""

    def __init__(self, apollo_shared, size, files):
        from vusnet.bench.augment import FIXTURE_PARTS, build_scene, load_real

        self.models, poses = load_real(apollo_shared / "car_models_json", FIXTURE_PARTS, apollo_shared / "car_poses")
        self.poses = [poses[i] for i in files]
        self.size, self.build = size, build_scene

    def __len__(self):
        return len(self.poses)

    def scene(self, index):
        return self.build(self.models, self.poses[index], self.size)


@pytest.fixture(scope="module")
def vhi_dataset(apollo_shared, body):
    from datamodules.augmented import AugmentedDataset

    return AugmentedDataset(_Scenes(apollo_shared, (846, 677), [0, 3, 7]), edit=_vhi_config(), seed=3)


def _vhi_config():
    from augment.edit import EditConfig

    return EditConfig(
        p_edit=1.0,
        parts=("door_fl", "door_fr", "door_bl", "door_br", "trunk", "bonnet"),
        p_movable=1.0,
        p_lights=0.0,
        p_human=1.0,
        max_humans=2,
        min_area=800,
    )


def test_edit_adds_people_with_labels(vhi_dataset):
    from augment.vocab import CATEGORY_PERSON, PART_OPEN_STATE, STATE_INDEX

    people = 0
    for i in range(len(vhi_dataset)):
        s = vhi_dataset.sample(0, i)
        persons = [x for x in s.instances if x.category_id == CATEGORY_PERSON]
        for p in persons:
            people += 1
            car = s.instances[p.extra["interaction"]["vehicle_index"]]
            part = p.extra["interaction"]["part"]
            assert car.category_id == 2 and car.states[STATE_INDEX[PART_OPEN_STATE[part]]] == 1
            assert not (car.mask & p.mask).any()  # the car's mask lost what the person hides
            assert p.keypoints.shape == (17, 3) and p.mask.sum() > 0
            vis = p.keypoints[p.keypoints[:, 2] == 2]
            near = ndimage.binary_dilation(p.mask, iterations=2)
            assert all(near[int(round(y)), int(round(x))] for x, y, _ in vis)
    assert people >= 2, f"{people} people in {len(vhi_dataset)} scenes with p_human=1; stats {vhi_dataset.edit_stats}"
    # Detection targets keep cars only (persons are labels for data and previews).
    _, target = vhi_dataset[(0, 0)]
    assert set(target["labels"].tolist()) <= {1, 2}


@pytest.mark.parametrize("seed", [8, 22])
def test_a_knee_behind_the_carried_case_is_not_visible(vhi_dataset, seed):
    # With these seeds a person carrying a case holds it in front of a knee: that knee's keypoint lies 3 px
    # outside the person's visible mask and was labelled visible (v = 2) before the case was tested.
    from augment.vocab import CATEGORY_PERSON
    from datamodules.augmented import AugmentedDataset

    sample = AugmentedDataset(vhi_dataset.source, edit=_vhi_config(), seed=seed).sample(0, 0)
    persons = [x for x in sample.instances if x.category_id == CATEGORY_PERSON]
    assert persons
    occluded = 0
    for p in persons:
        near = ndimage.binary_dilation(p.mask, iterations=1)
        for x, y, v in p.keypoints:
            assert v != 2 or near[int(round(y)), int(round(x))]
            occluded += int(v == 1 and not near[int(round(y)), int(round(x))])
    assert occluded >= 1  # the knee is still labelled, as occluded


def test_edit_with_people_is_deterministic(vhi_dataset):
    a, b = vhi_dataset.sample(1, 0), vhi_dataset.sample(1, 0)
    assert np.array_equal(a.image, b.image)
    assert [x.category_id for x in a.instances] == [x.category_id for x in b.instances]
    assert all(np.array_equal(x.mask, y.mask) for x, y in zip(a.instances, b.instances, strict=True))


@pytest.fixture(scope="module")
def bystander_dataset(apollo_shared, body):
    from dataclasses import replace

    from datamodules.augmented import AugmentedDataset

    cfg = replace(_vhi_config(), p_bystander=1.0, max_bystanders=2)
    return AugmentedDataset(_Scenes(apollo_shared, (846, 677), [0, 3]), edit=cfg, seed=3)


def test_edit_adds_bystanders_without_interaction(bystander_dataset):
    from augment.vocab import CATEGORY_PERSON
    from datamodules.sample import to_tensors

    counts = {"bystanders": 0, "interacting": 0}
    for i in range(len(bystander_dataset)):
        s = bystander_dataset.sample(0, i)
        persons = [x for x in s.instances if x.category_id == CATEGORY_PERSON]
        cars = [x for x in s.instances if x.category_id != CATEGORY_PERSON]
        for p in persons:
            counts["interacting" if "interaction" in p.extra else "bystanders"] += 1
            assert p.keypoints.shape == (17, 3) and p.mask.sum() > 0
            assert not any((c.mask & p.mask).any() for c in cars)  # the cars' masks lost what it hides
        _, target = to_tensors(s, keep_categories=(1, 2, 3))
        assert len(target["interactions"]) == sum("interaction" in p.extra for p in persons)  # none for bystanders
    assert counts["bystanders"] >= 2 and counts["interacting"] >= 1, counts


def test_edit_with_bystanders_is_deterministic_whatever_came_before(bystander_dataset):
    """A sample is the same in a process that drew others first or that starts with empty collider caches
    (what differs between DataLoader workers)."""
    from augment.human import synth

    a = bystander_dataset.sample(2, 1)
    synth._SOLIDS.clear()
    synth._COLLIDERS.clear()
    b = bystander_dataset.sample(2, 1)
    bystander_dataset.sample(2, 0)
    c = bystander_dataset.sample(2, 1)
    for other in (b, c):
        assert np.array_equal(a.image, other.image)
        assert [x.category_id for x in a.instances] == [x.category_id for x in other.instances]
        assert all(np.array_equal(x.mask, y.mask) for x, y in zip(a.instances, other.instances, strict=True))


def test_edit_with_zero_bystanders_is_unchanged(apollo_shared, vhi_dataset):
    from dataclasses import replace

    from datamodules.augmented import AugmentedDataset

    cfg = replace(_vhi_config(), p_bystander=0.0, max_bystanders=3)
    capped = AugmentedDataset(_Scenes(apollo_shared, (846, 677), [0, 3, 7]), edit=cfg, seed=3)
    a, b = vhi_dataset.sample(0, 1), capped.sample(0, 1)
    assert np.array_equal(a.image, b.image) and len(a.instances) == len(b.instances)
    assert all(
        np.array_equal(x.mask, y.mask) and x.extra == y.extra for x, y in zip(a.instances, b.instances, strict=True)
    )


def test_vus_vhi_config_composes():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from augment.edit import EditConfig
    from vusnet.paths import CONF_DIR

    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=["augment=vus_vhi"])
    edit = EditConfig.from_dict(OmegaConf.to_container(cfg.augment.edit, resolve=True))
    assert edit.p_human > 0 and edit.warp == "inverse"  # vus.yaml's settings plus people
    assert edit.p_bystander > 0 and edit.max_bystanders >= 1  # and bystanders
    assert EditConfig().p_bystander == 0.0  # VUS alone (augment=vus) adds none


def test_synthetic_vhi_worlds_hold_bystanders_and_bad_values_are_refused():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import vusnet.cli.train  # noqa: F401  (registers ${scaled:...})
    from datamodules.synthetic.world import WorldSettings
    from vusnet.config_checks import ConfigError, check_train_config
    from vusnet.paths import CONF_DIR

    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=["data=synthetic_vhi", "augment=vus_vhi"])
        bad = compose("train", overrides=["data=synthetic_vhi", "augment=vus_vhi", "augment.edit.p_bystander=1.5"])
        bad_world = compose("train", overrides=["data=synthetic_vhi", "data.val_world.bystander_fraction=-0.1"])
    for key in ("world", "val_world"):
        s = WorldSettings.from_dict(OmegaConf.to_container(cfg.data[key], resolve=True))
        assert s.people_fraction > 0 and s.bystander_fraction > 0 and s.max_bystanders >= 1, key
    check_train_config(cfg)
    with pytest.raises(ConfigError, match="'augment.edit.p_bystander': expected a probability in"):
        check_train_config(bad)
    with pytest.raises(ConfigError, match="'data.val_world.bystander_fraction'"):
        check_train_config(bad_world)
    from augment.edit import EditConfig

    with pytest.raises(ValueError, match="EditConfig.p_bystander"):
        EditConfig(p_bystander=2.0)
    with pytest.raises(ValueError, match="EditConfig.max_bystanders"):
        EditConfig(max_bystanders=-1)


# ------------------------------------------------------------- synthetic world: people in the test split
def test_synthetic_test_split_with_people(tmp_path, body):
    import json

    from pycocotools.coco import COCO

    from datamodules.synthetic import build_world
    from datamodules.vus_coco import decode_segmentation

    out = build_world(
        tmp_path / "w",
        progress=False,
        num_images=1,
        num_test_images=3,
        resolution=(640, 512),
        uncommon_fraction=1.0,
        people_fraction=1.0,
        workers=1,
        seed=1,
    )
    doc = json.loads((out / "vus_test.json").read_text())
    COCO(str(out / "vus_test.json"))  # pycocotools loads it as is
    anns = {a["id"]: a for a in doc["annotations"]}
    persons = [a for a in doc["annotations"] if a["category_id"] == 3]
    assert persons, "people_fraction=1 with every test car opened gave no person"
    for p in persons:
        car = anns[p["interaction"]["vehicle"]]
        assert car["image_id"] == p["image_id"] and p["interaction"]["part"] in car["opened_parts"]
        assert len(p["keypoints"]) == 51 and set(p["keypoints"][2::3]) <= {0, 1, 2}
        H, W = 512, 640
        pm = decode_segmentation(p["segmentation"], H, W, "person")
        cm = decode_segmentation(car["segmentation"], H, W, "car")
        assert pm.sum() == p["area"] and not (pm & cm).any()


@pytest.mark.slow
def test_synthetic_test_split_with_bystanders(tmp_path, body):
    import json

    from datamodules.synthetic import build_world
    from datamodules.vus_coco import VUSCocoDataset, decode_segmentation

    out = build_world(
        tmp_path / "w",
        progress=False,
        num_images=1,
        num_test_images=2,
        resolution=(640, 512),
        uncommon_fraction=1.0,
        people_fraction=1.0,
        bystander_fraction=1.0,
        max_bystanders=2,
        workers=1,
        seed=1,
    )
    doc = json.loads((out / "vus_test.json").read_text())
    persons = [a for a in doc["annotations"] if a["category_id"] == 3]
    bystanders = [a for a in persons if "interaction" not in a]
    assert bystanders and len(bystanders) < len(persons), "expected interacting people and bystanders"
    H, W = 512, 640
    for p in bystanders:
        assert len(p["keypoints"]) == 51 and p["num_keypoints"] > 0
        pm = decode_segmentation(p["segmentation"], H, W, "person")
        assert pm.sum() == p["area"]
        for car in (a for a in doc["annotations"] if a["image_id"] == p["image_id"] and a["category_id"] != 3):
            assert not (pm & decode_segmentation(car["segmentation"], H, W, "car")).any()
    # Its VUS test set loads, the bystanders as people without an interaction row.
    ds = VUSCocoDataset(out / "vus_test.json")
    n = sum(1 for i in range(len(ds)) for x in ds[i].instances if x.category_id == 3 and "interaction" not in x.extra)
    assert n == len(bystanders)
    assert json.loads((out / "world.json").read_text())["settings"]["bystander_fraction"] == 1.0


def test_world_without_people_keeps_its_cache_key():
    """Default worlds (no people, no bystanders) hash as they did before the people and bystander settings
    existed: caches stay valid."""
    import hashlib
    import json
    from dataclasses import asdict

    from datamodules.synthetic.world import WORLD_FORMAT_VERSION, WorldSettings

    s = WorldSettings()
    d = asdict(s)
    for k in ("workers", "people_fraction", "max_people", "bystander_fraction", "max_bystanders"):
        d.pop(k)
    d["format"] = WORLD_FORMAT_VERSION
    assert s.cache_key() == hashlib.sha256(json.dumps(d, sort_keys=True, default=list).encode()).hexdigest()[:20]
    assert WorldSettings(people_fraction=0.5).cache_key() != s.cache_key()
    # A cap without bystanders changes nothing; bystanders change the world.
    assert WorldSettings(max_bystanders=5).cache_key() == s.cache_key()
    with_people = WorldSettings(people_fraction=0.5)
    assert WorldSettings(people_fraction=0.5, max_bystanders=5).cache_key() == with_people.cache_key()
    assert WorldSettings(people_fraction=0.5, bystander_fraction=0.5).cache_key() != with_people.cache_key()
    assert WorldSettings(bystander_fraction=0.5).cache_key() != s.cache_key()


# ------------------------------------------------------------------------ bystanders (no interaction)
@pytest.fixture(scope="module")
def street(apollo_shared):
    """A real pose file's cars (real models, fixture parts), rendered shaded, with its fragments."""
    from augment.edit.scene import render_scene
    from datamodules.shaded_scenes import build_scene, load_real
    from vusnet.bench.augment import FIXTURE_PARTS

    models, poses = load_real(apollo_shared / "car_models_json", FIXTURE_PARTS, apollo_shared / "car_poses")
    scene = build_scene(models, poses[3], (846, 677))
    return scene, render_scene(scene)


def _people(street, seed, candidates=(), **kw):
    """``add_people`` on a copy of the street: (image, fragments, people, rng after)."""
    from augment.human.synth import add_people
    from augment.raster import Raster

    scene, state = street
    image = scene.image.copy()
    st = Raster.empty(*state.depth.shape)
    st.depth[:], st.mesh_id[:] = state.depth, state.mesh_id
    rng = np.random.default_rng(seed)
    people = add_people(image, st, scene.K, scene.cars, list(candidates), 1.0, rng, None, **kw)
    return image, st, people, rng


def _vehicles(scene, opened: dict):
    from augment.human.synth import scene_vehicle

    return [scene_vehicle(scene.cars, i, opened.get(i, {})) for i in range(len(scene.cars))]


def test_bystanders_at_closed_cars_are_persons_without_interaction(street):
    from augment.human.synth import HumanConfig, bystander_anchors

    scene, state = street
    image, st, people, _ = _people(street, 0, p_bystander=1.0, max_bystanders=3)
    anchors = bystander_anchors(scene.cars, scene.K, scene.size, HumanConfig())
    assert len(anchors) >= 2, anchors
    assert people and all(p.bystander for p in people), [(p.label, p.part) for p in people]
    assert all(p.part is None and p.label is None for p in people)
    assert len({p.car_index for p in people}) == len(people) and {p.car_index for p in people} <= set(anchors)
    seen = [p for p in people if p.area > 0]
    assert seen, "no bystander is visible"
    for p in seen:
        assert p.keypoints.shape == (17, 3) and set(np.unique(p.keypoints[:, 2])) <= {0.0, 1.0, 2.0}
        assert p.mask.sum() == p.area and (st.mesh_id[p.mask] == -1).all()  # the cars lose what it hides
        assert not np.array_equal(image[p.mask], scene.image[p.mask])
        near = ndimage.binary_dilation(p.mask, iterations=2)
        assert all(near[int(round(y)), int(round(x))] for x, y, v in p.keypoints if v == 2)
        ys, xs = np.nonzero(p.mask)
        assert p.bbox == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]


def test_bystander_stands_on_the_ground_clear_of_cars_and_opened_parts(street, body):
    """Beside a car with its front-left door opened, for several seeds: feet on the ground, no vertex inside any
    car near it (an independent finer solid), feet clear of the opened door, no vertex on the door."""
    from scipy.spatial import cKDTree

    from augment.camera import rotate_about_hinge
    from augment.human.placement import PlacementConfig, sample_surface
    from augment.human.synth import add_bystander, nearby_vehicles

    scene, state = street
    anchor = next(i for i, c in enumerate(scene.cars) if c.parts is not None and "door_fl" in c.parts.parts)
    angle = np.deg2rad(60.0)
    cars = _vehicles(scene, {anchor: {"door_fl": angle}})
    car = cars[anchor]
    near = nearby_vehicles(car, cars, PlacementConfig().bystander_gap[1] + 1.0)
    solids = {}
    p = car.parts.parts["door_fl"]
    door, _ = sample_surface(
        rotate_about_hinge(car.vertices, p.hinge.origin, p.hinge.direction, angle), car.faces[p.faces], 0.005
    )
    up = np.asarray(car.parts.frame["up"])
    clearance = PlacementConfig().bystander_clearance
    for seed in range(4):
        res = add_bystander(
            scene.image, state.depth, scene.K, car, None, np.random.default_rng(seed), nearby=near, body=body
        )
        assert res.interaction is None and res.placement.targets == {} and res.placement.luggage_vertices is None
        v = res.placement.body.vertices  # the anchor's model frame
        h = v @ up - res.placement.ground
        assert abs(h.min()) < 0.05 and h.max() > 1.2, f"seed {seed}: feet {h.min():.3f} m, top {h.max():.2f} m"
        cam = v @ car.R_g.T + car.t_g
        for o in near:
            key = o.name, len(o.vertices)
            if key not in solids:
                solids[key] = _solid(o.vertices, o.faces, 0.02)
            depth, lo = solids[key]
            q = (cam - o.t_g) @ o.R_g  # into o's model frame
            i = np.floor((q - lo) / 0.02).astype(int)
            ok = np.all((i >= 0) & (i < depth.shape), axis=1)
            d = depth[i[ok, 0], i[ok, 1], i[ok, 2]]
            assert d.size == 0 or d.max() <= 0.04, f"seed {seed}: body {d.max():.3f} m inside {o.name}"
        # Not at the opened part: the feet stay clear of the door on the ground, and no vertex touches it.
        feet = res.placement.body_to_model[1]
        gap = (door - feet) - np.outer((door - feet) @ up, up)  # on the ground plane
        assert np.linalg.norm(gap, axis=1).min() >= clearance - 1e-6
        dist, _ = cKDTree(door).query(v, distance_upper_bound=0.1)
        assert dist.min() > 0.02


def test_bystanders_keep_clear_of_interacting_people(street):
    scene, _ = street
    opened = [
        (i, "door_fl", np.deg2rad(60.0)) for i, c in enumerate(scene.cars) if c.parts and "door_fl" in c.parts.parts
    ]
    for seed in (1, 2):  # seeds whose door placements succeed for one car at least
        _, _, people, _ = _people(street, seed, opened, max_people=2, p_bystander=1.0, max_bystanders=3)
        kinds = [p.bystander for p in people]
        assert kinds == sorted(kinds), "interacting people first, then bystanders"
        assert not all(kinds) and any(kinds), kinds
        for k, p in enumerate(people):  # masks own their pixels: no two people share one
            for q in people[k + 1 :]:
                assert not (p.mask & q.mask).any()


def test_bystander_keeps_clear_of_points_to_avoid(street, body):
    """A bystander drawn with the ground point of an earlier one to avoid stands a clearance away from it."""
    from augment.human.placement import PlacementConfig
    from augment.human.synth import add_bystander, nearby_vehicles

    scene, state = street
    cars = _vehicles(scene, {})
    car = cars[2]
    near = nearby_vehicles(car, cars, 2.6)
    first = add_bystander(
        scene.image, state.depth, scene.K, car, None, np.random.default_rng(3), nearby=near, body=body
    )
    feet = car.R_g @ first.placement.body_to_model[1] + car.t_g  # camera frame
    again = add_bystander(
        scene.image, state.depth, scene.K, car, None, np.random.default_rng(3), nearby=near, avoid=feet[None], body=body
    )
    up = car.R_g @ np.asarray(car.parts.frame["up"])
    d = car.R_g @ again.placement.body_to_model[1] + car.t_g - feet
    assert np.linalg.norm(d - (d @ up) * up) >= PlacementConfig().bystander_clearance
    assert again.placement.extra["rejected"].get("clearance", 0) >= 1  # the first draw (the same spot) was refused


def test_bystanders_same_seed_same_sample(street):
    a_img, _, a, a_rng = _people(street, 5, p_bystander=1.0, max_bystanders=3)
    b_img, _, b, b_rng = _people(street, 5, p_bystander=1.0, max_bystanders=3)
    c_img, _, c, _ = _people(street, 6, p_bystander=1.0, max_bystanders=3)
    assert a and np.array_equal(a_img, b_img) and a_rng.bit_generator.state == b_rng.bit_generator.state
    assert [(p.car_index, p.area, p.bbox) for p in a] == [(p.car_index, p.area, p.bbox) for p in b]
    assert all(np.array_equal(p.keypoints, q.keypoints) for p, q in zip(a, b, strict=True))
    assert not np.array_equal(a_img, c_img)


def test_zero_bystanders_draw_nothing(street):
    """p_bystander 0 (whatever the cap) adds nobody and leaves the rng where it was without bystanders."""
    scene, _ = street
    opened = [
        (i, "door_fl", np.deg2rad(60.0)) for i, c in enumerate(scene.cars) if c.parts and "door_fl" in c.parts.parts
    ]
    img0, _, p0, rng0 = _people(street, 1, opened, max_people=2)
    img1, _, p1, rng1 = _people(street, 1, opened, max_people=2, p_bystander=0.0, max_bystanders=4)
    assert p0 and not any(p.bystander for p in p0)
    assert np.array_equal(img0, img1) and rng0.bit_generator.state == rng1.bit_generator.state
    assert [(p.car_index, p.label, p.area) for p in p0] == [(p.car_index, p.label, p.area) for p in p1]
    img2, st2, p2, rng2 = _people(street, 2, (), p_bystander=0.0, max_bystanders=4)  # nothing to do at all
    assert p2 == [] and np.array_equal(img2, scene.image)
    assert rng2.bit_generator.state == np.random.default_rng(2).bit_generator.state
