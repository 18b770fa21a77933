"""VUS editing (augment.edit): geometry of eqs. 1-2, KNN blending (eqs. 3-4), zero-angle identity, labels,
determinism, compositing and the awkward cases (truncated, occluded, behind the camera, tiny)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from augment.camera import backproject, model_to_camera, pose_to_rt, project
from augment.edit import (
    CarEdit,
    EditConfig,
    PartMotion,
    bbox_from_mask,
    car_stats,
    edit_scene,
    knn_fill,
    model_data,
    render_scene,
)
from augment.edit.lights import AMBER, BLOOM_GAIN, RED
from augment.edit.scene import PART_INDEX
from augment.shading import srgb_to_linear
from augment.vocab import CATEGORY_CAR, CATEGORY_CAR_UNCOMMON, STATE_INDEX
from tests.conftest import near, spread
from tests.edit_scenes import make_scene, pose_front_left

DOOR_OPEN = (PartMotion("door_fl", np.deg2rad(55.0)),)


@pytest.fixture(scope="module")
def scene():
    # front-left view: the opened door shows its outer (warped) side
    return make_scene([pose_front_left(heading=2.0, z=8.0)])


def _door_pixels(scene, raster, car=0):
    data = model_data(scene.cars[car])
    own = (raster.mesh_id == car) & (raster.face_id >= 0)
    sel = np.zeros_like(own)
    sel[own] = data.face_part[raster.face_id[own]] == PART_INDEX["door_fl"]
    return sel


def test_eq1_then_projection_returns_the_pixel(scene):
    raster = render_scene(scene)
    rows, cols = np.nonzero(_door_pixels(scene, raster))
    assert rows.size > 200
    uv = np.stack([cols, rows], 1).astype(np.float64)
    R_g, t_g = pose_to_rt(scene.cars[0].pose)
    P = backproject(uv, raster.depth[rows, cols].astype(np.float64), scene.K, R_g, t_g)  # model frame
    uv2, _ = project(model_to_camera(P, scene.cars[0].pose), scene.K)
    # float32 depth of the z-buffer bounds the round trip
    assert np.abs(uv2 - uv).max() < 1e-3
    # and the points lie on the door: within the door faces' model-frame box
    door = model_data(scene.cars[0]).vertices[
        model_data(scene.cars[0]).faces[scene.cars[0].parts.parts["door_fl"].faces]
    ]
    lo, hi = door.reshape(-1, 3).min(0) - 1e-3, door.reshape(-1, 3).max(0) + 1e-3
    assert np.all((lo <= P) & (hi >= P))


def test_knn_fill_weights_match_eqs_3_4():
    rng = np.random.default_rng(3)
    valid = rng.uniform(0, 20, size=(40, 2))
    vals = rng.uniform(0, 255, size=(40, 3))
    hole = np.array([[10.0, 10.0]])
    got = knn_fill(valid, vals, hole)[0]
    d = np.linalg.norm(valid - hole, axis=1)
    order = np.argsort(d)
    d_max = d[order[8]]  # (K+1)-th nearest, K = 8
    w = (1 - d[order[:8]] ** 2 / d_max**2) ** 2
    w /= w.sum()
    np.testing.assert_allclose(got, w @ vals[order[:8]], rtol=1e-5)
    # a constant field stays constant, with fewer than K+1 valued pixels too
    np.testing.assert_allclose(knn_fill(valid[:3], np.full((3, 3), 7.0), rng.uniform(0, 20, (5, 2))), 7.0, rtol=1e-6)
    assert knn_fill(valid[:0], vals[:0], hole).shape == (1, 3)


@pytest.mark.parametrize("warp", ["inverse", "forward_knn"])
def test_zero_angle_edit_leaves_image_unchanged(scene, warp):
    edit = CarEdit(0, (PartMotion("door_fl", 0.0),))
    res = edit_scene(scene, np.random.default_rng(0), EditConfig(warp=warp), edits=[edit])
    diff = np.abs(res.image.astype(int) - scene.image.astype(int))
    door = _door_pixels(scene, render_scene(scene))
    if warp == "inverse":
        assert diff.max() <= 1
    else:  # splat + KNN + bilateral filter: small changes inside the part only
        assert diff[door].mean() < 3.0
        assert diff[~door].max() == 0


@pytest.mark.parametrize("warp", ["inverse", "forward_knn"])
def test_opened_door_labels_agree_with_pixels(scene, warp):
    res = edit_scene(scene, np.random.default_rng(0), EditConfig(warp=warp), edits=[CarEdit(0, DOOR_OPEN)])
    (lab,) = res.labels
    assert lab.category == CATEGORY_CAR_UNCOMMON
    assert lab.states[STATE_INDEX["door_fl_open"]] == 1 and lab.states.sum() == 1
    assert lab.bbox == bbox_from_mask(lab.mask) and lab.area == lab.mask.sum()
    # the part mask is visible pixels of the car
    assert lab.part_mask.sum() > 100 and not (lab.part_mask & ~lab.mask).any()
    # every changed pixel belongs to the edited car's new silhouette; nothing else moved
    changed = np.any(res.image != scene.image, axis=2)
    assert changed.sum() > 200
    assert not (changed & ~lab.mask).any()
    # the opened door moved: its pixels now lie where body or background was
    assert (lab.part_mask & ~_door_pixels(scene, render_scene(scene))).sum() > 100


def test_same_seed_same_edit(scene):
    cfg = EditConfig(p_edit=1.0, p_lights=0.5)
    a = edit_scene(scene, np.random.default_rng(7), cfg)
    b = edit_scene(scene, np.random.default_rng(7), cfg)
    assert a.edits == b.edits and a.edits
    np.testing.assert_array_equal(a.image, b.image)
    for la, lb in zip(a.labels, b.labels, strict=True):
        np.testing.assert_array_equal(la.mask, lb.mask)
        np.testing.assert_array_equal(la.part_mask, lb.part_mask)
        np.testing.assert_array_equal(la.states, lb.states)
    drawn = {tuple(edit_scene(scene, np.random.default_rng(s), cfg).edits[0].motions) for s in range(6)}
    assert len(drawn) > 1


def test_car_in_front_stays_in_front_and_open_part_covers_car_behind():
    # car 0 edited; car 1 nearer and partly in front of car 0's door; car 2 behind car 0's door swing
    near = pose_front_left(heading=0.9, z=6.0, x=-2.6)
    scene = make_scene([pose_front_left(heading=0.9, z=9.0), near, pose_front_left(heading=0.9, z=14.0, x=-3.5)])
    before = render_scene(scene)
    res = edit_scene(scene, np.random.default_rng(0), EditConfig(), edits=[CarEdit(0, DOOR_OPEN)])
    front_car = before.mesh_id == 1
    assert front_car.sum() > 100
    np.testing.assert_array_equal(res.image[front_car], scene.image[front_car])
    lab = {label.car_index: label for label in res.labels}
    assert lab[1].category == CATEGORY_CAR and lab[1].states.sum() == 0
    np.testing.assert_array_equal(lab[1].mask, front_car)
    # instance masks partition the image: no pixel in two cars
    total = sum(label.mask.astype(int) for label in res.labels)
    assert total.max() == 1
    # pixels car 0 took from car 2 (the door swinging over it) left car 2's mask
    took = lab[0].mask & (before.mesh_id == 2)
    assert not (took & lab[2].mask).any()


@pytest.mark.parametrize("warp", ["inverse", "forward_knn"])
def test_awkward_cars_do_not_crash(warp):
    poses = [
        pose_front_left(heading=0.9, z=7.0, x=-5.0),  # partly outside the image (left border)
        pose_front_left(heading=-0.9, z=9.0, x=2.0),  # door_fl on the far side: fully occluded part
        np.array([0.0, 0.9, np.pi, 0.0, 1.0, -6.0]),  # behind the camera
        np.array([0.0, 0.9, np.pi, 0.0, 1.0, 0.5]),  # crossing the camera plane
        pose_front_left(heading=0.9, z=300.0, x=3.0),  # tiny
    ]
    scene = make_scene(poses)
    edits = [CarEdit(i, DOOR_OPEN, ("alarm",)) for i in range(len(poses))]
    res = edit_scene(scene, np.random.default_rng(0), EditConfig(warp=warp), edits=edits)
    assert res.image.shape == scene.image.shape
    for label in res.labels:
        assert label.bbox == bbox_from_mask(label.mask)
        assert not (label.part_mask & ~label.mask).any()
    assert 2 not in {label.car_index for label in res.labels}  # behind the camera: not in the image
    # the sampler skips them with counted reasons
    res = edit_scene(scene, np.random.default_rng(0), EditConfig(p_edit=1.0))
    assert res.stats["behind_camera"] == 1
    # crossing the camera plane: truncated; the left-border car is also mostly hidden by that one, and
    # the occlusion check comes first
    assert res.stats["truncated"] >= 1 and res.stats["truncated"] + res.stats["occluded"] >= 2
    assert res.stats["too_small"] == 1


def test_lights_add_an_emission_with_bloom():
    """A lit lamp adds its emission to what its pixels reflect, in linear radiance, and the camera clips:
    red saturates on a stop lamp whose green stays low, an amber lamp reads pale yellow, a brighter
    emission is brighter everywhere, and the bloom lights the pixels next to the lamp only."""
    scene = make_scene([pose_front_left(heading=0.9, z=7.0)])  # rear-left view: taillights visible
    raster = render_scene(scene)
    data = model_data(scene.cars[0])
    own = raster.face_id >= 0
    fp = np.full(raster.face_id.shape, -2)
    fp[own] = data.face_part[raster.face_id[own]]
    lamps = np.isin(fp, [PART_INDEX["taillight_left"], PART_INDEX["taillight_right"]])
    assert lamps.sum() > 20

    def lit(items, emission=None):
        return edit_scene(
            scene, np.random.default_rng(0), EditConfig(), edits=[CarEdit(0, (), items, lamp_emission=emission)]
        )

    stop, hazard = lit(("taillight_stop",)), lit(("alarm",))
    emission = float(np.mean(EditConfig().lamp_emission))  # a hand-made edit's: the drawn range's middle
    before = srgb_to_linear(scene.image[lamps])
    for res, colour in ((stop, RED), (hazard, AMBER)):
        after = srgb_to_linear(res.image[lamps])
        floor = np.minimum(1.0, before + emission * colour)
        ceiling = np.minimum(1.0, before + emission * colour * (1 + BLOOM_GAIN))
        assert (after >= floor - 0.01).all() and (after <= ceiling + 0.01).all()
    r, g, b = stop.image[lamps].astype(float).mean(0)
    assert (stop.image[lamps][:, 0] == 255).all() and g < 0.6 * r
    r, g, b = hazard.image[lamps].astype(float).mean(0)
    assert r == 255 and g > 0.8 * r and b < 0.6 * g  # bright amber: red and green clip, blue stays low
    dim, bright = lit(("taillight_stop",), 1.5), lit(("taillight_stop",), 6.5)
    assert (bright.image[lamps] >= dim.image[lamps]).all() and (bright.image[lamps] > dim.image[lamps]).any()
    # bloom: the pixels next to a lamp brighten, pixels well away from it do not change
    ring = cv2.dilate(lamps.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~lamps
    far = ~cv2.dilate(lamps.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    assert (stop.image[ring].astype(int).sum(1) > scene.image[ring].astype(int).sum(1)).mean() > 0.5
    assert (stop.image[far] == scene.image[far]).all()
    (lab,) = stop.labels
    assert lab.category == CATEGORY_CAR_UNCOMMON and lab.states[STATE_INDEX["taillight_stop"]] == 1
    assert (lab.part_mask == (lamps & lab.mask)).all()


def test_the_sampler_draws_each_light_events_emission_in_its_range():
    with pytest.raises(ValueError, match="lamp_emission"):
        EditConfig(lamp_emission=(0.0, 2.0))
    with pytest.raises(ValueError, match="lamp_emission"):
        EditConfig(lamp_emission=(3.0, 2.0))
    scene = make_scene([pose_front_left(heading=0.9, z=7.0)])
    config = EditConfig(p_edit=1.0, p_movable=0.0, p_lights=1.0, lamp_emission=(2.0, 3.0))
    drawn = [edit_scene(scene, np.random.default_rng(s), config).edits[0].lamp_emission for s in range(8)]
    assert all(2.0 <= e <= 3.0 for e in drawn) and len(set(drawn)) == len(drawn)


def test_a_lamp_seen_from_behind_stays_dark():
    """Lamp faces that show their back (a lamp seen from inside the body, through an opening) do not light
    up: the same taillights with their winding reversed are left as they are and not labelled lit."""
    scene = make_scene([pose_front_left(heading=0.9, z=7.0)])
    car = scene.cars[0]
    faces = car.faces.copy()
    lamp_faces = np.concatenate([car.parts.parts[n].faces for n in ("taillight_left", "taillight_right")])
    faces[lamp_faces] = faces[lamp_faces][:, ::-1]
    flipped = replace(scene, cars=[replace(car, faces=faces)])
    raster = render_scene(flipped)
    own = raster.face_id >= 0
    is_lamp = np.zeros(own.shape, bool)
    is_lamp[own] = np.isin(raster.face_id[own], lamp_faces)
    assert is_lamp.sum() > 20 and raster.backface[is_lamp].all()
    res = edit_scene(flipped, np.random.default_rng(0), EditConfig(), edits=[CarEdit(0, (), ("taillight_stop",))])
    assert (res.image[is_lamp] == flipped.image[is_lamp]).all()
    assert all(lab.states[STATE_INDEX["taillight_stop"]] == 0 for lab in res.labels)


def test_reverse_side_opening_and_envmap():
    # rear-left view: the opened door swings towards the camera showing its inside
    scene = make_scene([pose_front_left(heading=0.3, z=8.0)])
    motion = (PartMotion("door_fl", np.deg2rad(55.0)),)
    on = edit_scene(
        scene, np.random.default_rng(0), EditConfig(envmap="image", relight=False), edits=[CarEdit(0, motion)]
    )
    off = edit_scene(scene, np.random.default_rng(0), EditConfig(envmap="none"), edits=[CarEdit(0, motion)])
    (lab,) = on.labels
    closed = render_scene(scene).mesh_id == 0
    # the door sticks out of the closed silhouette, over the background
    assert (lab.mask & ~closed).sum() > 300
    # the revealed opening is interior gray (the paper's fill)
    gray = np.all(on.image == EditConfig().gray, axis=2)
    assert (gray & closed & ~lab.part_mask).sum() > 50
    assert on.env_map is not None and on.env_map.sh.shape == (9, 3)
    diff = np.any(on.image != off.image, axis=2)
    assert diff.sum() > 30  # the reverse side differs: shaded vs flat
    vals = off.image[diff].reshape(-1, 3)
    assert len(np.unique(vals, axis=0)) <= 3  # flat colour (one per part)


def test_recorded_regions_cover_what_the_edit_wrote(scene):
    from augment.edit import REGIONS

    motion = (PartMotion("door_fl", np.deg2rad(55.0)), PartMotion("bonnet", np.deg2rad(40.0)))
    res = edit_scene(
        scene,
        np.random.default_rng(0),
        EditConfig(),
        edits=[CarEdit(0, motion, ("headlight_left_turn",))],
        record_regions=True,
    )
    assert set(res.regions) == set(REGIONS)
    (lab,) = res.labels
    changed = np.any(res.image != scene.image, axis=2)
    written = np.any([res.regions[r] for r in REGIONS], axis=0)
    glow = changed & ~written  # a lit lamp's glow spills around the lamp, the only unrecorded change
    assert not (glow & ~near(res.regions["lamps"], 12)).any()
    assert res.regions["outer_side"].sum() > 100 and res.regions["lamps"].sum() > 0
    # the moved part's two sides are the part mask; the regions do not overlap
    moved_sides = res.regions["outer_side"] | res.regions["reverse_side"]
    assert not (moved_sides & ~lab.part_mask).any()
    total = sum(int(res.regions[r].sum()) for r in ("outer_side", "reverse_side", "opening"))
    assert total == int((res.regions["outer_side"] | res.regions["reverse_side"] | res.regions["opening"]).sum())
    assert edit_scene(scene, np.random.default_rng(0), EditConfig(), edits=[CarEdit(0, motion)]).regions is None


def test_relighting_follows_the_light(scene):
    from augment.edit.movable import part_rotation, relight_moved, render_opened
    from augment.shading import EnvMap

    car = scene.cars[0]
    opened = render_opened(car, DOOR_OPEN, scene.K, *scene.size)
    rows, cols = np.nonzero(opened.moved & ~opened.raster.backface)
    assert rows.size > 100
    rgb = np.full((rows.size, 3), 128.0, np.float32)
    uniform = EnvMap(np.full((16, 32, 3), 0.5, np.float32), sun_direction=[0, -1, 0], sun_irradiance=[0, 0, 0])
    np.testing.assert_allclose(relight_moved(rgb, rows, cols, car, opened, uniform), rgb, atol=1.0)
    # A black sky and a sun along the closed door's outward normal (the car's left, camera frame): the
    # opened door (55 degrees) turns away from the sun and darkens; with the sun along its opened normal
    # it brightens.
    R = pose_to_rt(car.pose)[0]
    R_o, _ = part_rotation(car, DOOR_OPEN[0])
    left = np.asarray(car.parts.frame["left"], float)
    levels = []
    for normal in (R @ left, R @ R_o @ left):
        sun = EnvMap(np.zeros((16, 32, 3), np.float32), sun_direction=normal, sun_irradiance=[3, 3, 3])
        levels.append(float(np.median(relight_moved(rgb, rows, cols, car, opened, sun)[:, 0])))
    assert levels[0] < 110 < 140 < levels[1], levels


def test_relighting_scales_each_pixel_and_fits_one_albedo_per_part(scene):
    """The warped colours change by a ratio of the shading model: a darker decal on the door stays the same
    fraction of the paint's radiance, and a glint on a few pixels does not set the panel's albedo."""
    from augment.edit.movable import relight_moved, render_opened
    from augment.shading import EnvMap, srgb_to_linear

    car = scene.cars[0]
    opened = render_opened(car, DOOR_OPEN, scene.K, *scene.size)
    rows, cols = np.nonzero(opened.moved & ~opened.raster.backface)
    R = pose_to_rt(car.pose)[0]
    left = np.asarray(car.parts.frame["left"], float)
    # The sun along the closed door's outward normal: the door turns away from it and darkens.
    sun = EnvMap(np.full((16, 32, 3), 0.05, np.float32), sun_direction=R @ left, sun_irradiance=[3, 3, 3])
    rgb = np.full((rows.size, 3), 160.0, np.float32)
    decal = (np.arange(rows.size) % 7) == 0
    rgb[decal] = 90.0
    out = relight_moved(rgb, rows, cols, car, opened, sun)
    lin_in, lin_out = srgb_to_linear(rgb.astype(np.uint8)), srgb_to_linear(out.astype(np.uint8))
    assert np.median(out[~decal, 0]) < 130  # the panel changed
    # Pixel by pixel, against a paint neighbour on the same face (shading is smooth over a face).
    face = opened.raster.face_id[rows, cols]
    ratios = []
    for f in np.unique(face[decal]):
        d, p = np.flatnonzero(decal & (face == f)), np.flatnonzero(~decal & (face == f))
        if p.size:
            ratios.append((lin_out[d, 0].mean() / lin_out[p, 0].mean()) / (lin_in[d, 0].mean() / lin_in[p, 0].mean()))
    assert len(ratios) > 5
    np.testing.assert_allclose(np.median(ratios), 1.0, atol=0.05)
    # A glint on 2% of the pixels leaves the others as they were without it (one albedo per part).
    glint = rgb.copy()
    glint[(np.arange(rows.size) % 50) == 1] = 255.0
    keep = (np.arange(rows.size) % 50) != 1
    shifted = relight_moved(glint, rows, cols, car, opened, sun)[keep, 0] - out[keep, 0]
    assert np.abs(np.median(shifted)) <= 3.0


def test_real_models_with_fixture_parts_open_a_door(real_instances, real_parts_dir):
    """Real ApolloCar3D models, real poses, the hand-made part fixtures where they exist and the automatic
    annotation for the other models: an opened door stays a car."""
    from augment.camera import APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, scale_intrinsics
    from augment.edit import Scene, SceneCar
    from augment.parts import load_parts
    from tests.edit_scenes import HALF_H, HALF_W
    from vusnet.bench.augment import FIXTURE_PARTS, render_shaded

    K = scale_intrinsics(APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, (2 * HALF_W, 2 * HALF_H))
    opened = 0
    for model, pose in spread(real_instances, 8):
        fixture = FIXTURE_PARTS / f"{model.name}.json"
        parts_file = fixture if fixture.exists() else real_parts_dir / f"{model.name}.json"
        if not parts_file.exists():
            continue
        parts = load_parts(parts_file, num_faces=model.faces.shape[0])
        assert set(parts.movable()) >= {"door_fl", "door_fr", "bonnet"}
        car = SceneCar(vertices=model.vertices, faces=model.faces, pose=np.asarray(pose), parts=parts, model=model.name)
        scene = Scene(image=np.zeros((2 * HALF_H, 2 * HALF_W, 3), np.uint8), K=K, cars=[car])
        scene.image = render_shaded(scene)
        (st,) = car_stats(scene, render_scene(scene))
        door = max(("door_fl", "door_fr"), key=lambda p: st.part_pixels.get(p, 0))
        if st.part_pixels.get(door, 0) < 50:
            continue
        res = edit_scene(
            scene, np.random.default_rng(0), EditConfig(), edits=[CarEdit(0, (PartMotion(door, np.deg2rad(60.0)),))]
        )
        (lab,) = res.labels
        assert lab.states[STATE_INDEX[f"{door}_open"]] == 1
        assert lab.part_mask.sum() > 30 and not (lab.part_mask & ~lab.mask).any()
        changed = np.any(res.image != scene.image, axis=2)
        assert not (changed & ~lab.mask).any()
        opened += 1
    assert opened >= 2


@pytest.mark.slow
def test_preview_cli_writes_a_grid(tmp_path, apollo_shared):
    from hydra import compose, initialize_config_dir

    from vusnet.cli.augment import preview
    from vusnet.paths import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            config_name="augment_preview",
            return_hydra_config=False,
            overrides=[
                "preview.num=1",
                "preview.width=846",
                "preview.cell_width=320",
                f"preview.out={tmp_path / 'p.png'}",
                f"paths.root_dir={tmp_path}",
                f"paths.output_dir={tmp_path}",
                f"paths.shared_dir={apollo_shared.parent}",
            ],
        )
    import cv2

    out = preview(cfg)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] == 3 * 320 + 12


def test_augment_configs_map_onto_edit_config():
    from omegaconf import OmegaConf

    from vusnet.paths import CONF_DIR

    vus = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "augment" / "vus.yaml"))
    cfg = EditConfig.from_dict(vus["edit"])
    assert cfg == EditConfig(**vus["edit"]) and cfg.warp in ("inverse", "forward_knn")
    assert OmegaConf.load(CONF_DIR / "augment" / "none.yaml").edit is None
    with pytest.raises(ValueError, match="EditConfig.warp"):
        EditConfig(warp="splat")
    with pytest.raises(ValueError, match="unknown keys"):
        EditConfig.from_dict({"p_edt": 1.0})


def test_pixel_thresholds_scale_with_the_image_width():
    from augment.edit.sampler import CarStats, plan_edits

    scene = make_scene([pose_front_left(heading=2.0, z=8.0)])
    width = scene.size[1]
    stats = [
        CarStats(visible_pixels=1000, own_pixels=1000, truncation=0.0, behind_camera=False, part_pixels={"door_fl": 50})
    ]
    # 1500 pixels at this width: the 1000-pixel car is too small; given at twice this width the threshold
    # is a quarter (375 pixels) here and the car is edited.
    _, reasons = plan_edits(scene, stats, EditConfig(p_edit=1.0, min_area=1500), np.random.default_rng(0))
    assert reasons["too_small"] == 1 and reasons["edited"] == 0
    edits, reasons = plan_edits(
        scene, stats, EditConfig(p_edit=1.0, min_area=1500, pixels_at_width=2 * width), np.random.default_rng(0)
    )
    assert reasons["edited"] == 1 and edits[0].motions


def test_occluded_car_is_skipped_by_its_visible_fraction():
    # The second car stands right behind the first: most of it is hidden.
    scene = make_scene([pose_front_left(heading=2.0, z=8.0), pose_front_left(heading=2.0, z=10.0)])
    loose = EditConfig(p_edit=1.0, min_area=50, min_visible_fraction=0.0, max_truncation=1.0)
    res = edit_scene(scene, np.random.default_rng(0), loose)
    assert res.stats["occluded"] == 0 and res.stats["edited"] == 2
    res = edit_scene(scene, np.random.default_rng(0), replace(loose, min_visible_fraction=0.6))
    assert res.stats["occluded"] == 1 and res.stats["edited"] == 1
    assert [e.car_index for e in res.edits] == [0]
