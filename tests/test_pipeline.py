"""The training-sample pipeline: reduced JPEG decode keeps labels, per-car pixel grouping and boxes, stage
timings, and the ``vusnet-bench pipeline`` benchmark on a tiny tree."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from augment.edit.labels import bbox_from_pixels, pixels_by_car
from augment.masks import bbox_from_mask
from datamodules.augmented import (
    PIPELINE_STAGES,
    ApolloSceneSource,
    AugmentedDataset,
    SyntheticSceneSource,
    decode_reduction,
    synthetic_world,
)
from datamodules.sample import to_tensors
from datamodules.transforms import TrainTransform

WORLD = dict(num_images=3, num_test_images=0, seed=5, resolution=[640, 512], num_models=3, workers=1, val_fraction=0)
EDIT = dict(p_edit=1.0, min_area=150, min_part_pixels=10, p_lights=0.5)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return synthetic_world(WORLD, tmp_path_factory.mktemp("synth"))


def test_decode_reduction_picks_the_largest_factor_that_still_covers_the_size():
    real = (3384, 2710)
    assert decode_reduction(real, (1333, 1068)) == 2  # 1692 x 1355 >= 1333 x 1068; 846 wide would not be
    assert decode_reduction(real, (846, 677)) == 4  # ceil(2710 / 4) = 678 >= 677
    assert decode_reduction(real, (1692, 1355)) == 2
    assert decode_reduction(real, (1693, 1355)) == 1
    assert decode_reduction(real, (423, 339)) == 8  # ceil(2710 / 8) = 339
    assert decode_reduction(real, (3384, 2710)) == 1
    assert decode_reduction(real, None) == 1


def test_pixels_by_car_and_their_boxes_by_hand():
    mesh_id = np.array(
        [
            [-1, 0, 0, -1],
            [1, 0, -1, -1],
            [1, 1, -1, 2],
        ],
        dtype=np.int32,
    )
    pix, starts = pixels_by_car(mesh_id, 4)
    assert starts.tolist() == [0, 3, 6, 7, 7]  # car 3 owns nothing
    assert pix.tolist() == [1, 2, 5, 4, 8, 9, 11]  # each car's pixels in raster order
    assert bbox_from_pixels(pix[0:3], 4) == (1.0, 0.0, 2.0, 2.0)
    assert bbox_from_pixels(pix[3:6], 4) == (0.0, 1.0, 2.0, 2.0)
    assert bbox_from_pixels(pix[6:7], 4) == (3.0, 2.0, 1.0, 1.0)
    assert bbox_from_pixels(pix[7:7], 4) == (0.0, 0.0, 0.0, 0.0)
    # Against the mask-based box on a random label map.
    rng = np.random.default_rng(1)
    ids = rng.integers(-1, 6, size=(37, 53)).astype(np.int32)
    ids[:, :9] = -1
    pix, starts = pixels_by_car(ids, 7)
    for i in range(7):
        assert bbox_from_pixels(pix[starts[i] : starts[i + 1]], 53) == bbox_from_mask(ids == i)
        assert sorted(pix[starts[i] : starts[i + 1]].tolist()) == np.flatnonzero(ids == i).tolist()


def _dataset(world, size, reduced: bool, edit=EDIT):
    source = ApolloSceneSource(world, split="train", size=size, reduced_decode=reduced)
    return AugmentedDataset(source, edit=edit, seed=3, transform=TrainTransform(size=size))


def test_reduced_decode_gives_the_same_labels_and_nearly_the_same_pixels(world):
    size = (320, 256)
    from datamodules.augmented import stored_image_size

    tree = ApolloSceneSource(world, split="train").tree
    assert stored_image_size(tree[0].image_path) == (640, 512)
    assert decode_reduction((640, 512), size) == 2
    fast, full = _dataset(world, size, True), _dataset(world, size, False)
    edited = 0
    for epoch in (0, 1):
        for i in range(len(fast)):
            (ia, ta), (ib, tb) = fast[(epoch, i)], full[(epoch, i)]
            for k in ("boxes", "labels", "masks", "part_masks", "states"):
                assert torch.equal(ta[k], tb[k]), (epoch, i, k)
            assert ta["sample_stats"] == tb["sample_stats"]
            edited += int((ta["labels"] == 2).sum())
            assert ia.dtype == ib.dtype == torch.uint8
            diff = (ia.float() - ib.float()).abs()
            assert ia.shape == ib.shape == (3, 256, 320)
            assert 0 < float(diff.mean()) < 2.0  # another downsampling filter, not another image
    assert edited > 0  # the labels compared include edited cars


def test_stage_timings_cover_every_stage_and_change_nothing(world):
    ds = _dataset(world, (320, 256), True)
    timings: dict[str, float] = {}
    timed = ds.sample(1, 0, timings=timings)
    plain = ds.sample(1, 0)
    expected = set(PIPELINE_STAGES) - {"tensors", "collate"}  # those two are timed by the callers
    assert set(timings) == expected
    assert all(v >= 0 for v in timings.values()) and timings["read"] > 0 and timings["render"] > 0
    assert np.array_equal(timed.image, plain.image)
    ta, tb = to_tensors(timed)[1], to_tensors(plain)[1]
    for k in ("boxes", "labels", "masks", "part_masks", "states"):
        assert torch.equal(ta[k], tb[k])


def test_instance_boxes_are_the_boxes_of_their_masks(world):
    ds = AugmentedDataset(SyntheticSceneSource(WORLD, cache_root=world.parent), edit=EDIT, seed=1)
    sample = ds.sample(0, 1)
    assert sample.instances
    for inst in sample.instances:
        x, y, w, h = bbox_from_mask(inst.mask)
        assert inst.box.tolist() == [x, y, x + w, y + h]


@pytest.mark.slow
def test_pipeline_benchmark_on_a_tiny_tree(world):
    from vusnet.bench.pipeline import report, run

    result = run(root=str(world), sizes="320x256", augments="none,vus", epochs=1, passes=1, workers="1")
    configs = {(c["augment"], c["variant"]): c for c in result["configs"]}
    assert set(configs) == {("none", "reduced"), ("none", "full"), ("vus", "reduced"), ("vus", "full")}
    for c in configs.values():
        assert c["samples"] == 3 and c["samples_per_s"] > 0
        assert c["ms_per_sample"] == pytest.approx(1e3 / c["samples_per_s"])
        assert set(c["stages_ms"]) == set(PIPELINE_STAGES)
        assert sum(c["stages_ms"].values()) <= c["ms_per_sample"] * 1.01  # stages are parts of the whole
    assert configs[("none", "reduced")]["uncommon_per_sample"] == 0
    assert configs[("vus", "reduced")]["uncommon_per_sample"] > 0
    assert all(c["labels_identical"] for c in result["comparisons"]) and len(result["comparisons"]) == 2
    rows = {w["handoff"]: w for w in result["workers"]}
    assert [w["workers"] for w in result["workers"]] == [1, 1] and set(rows) == {"now", "before"}
    assert all(w["samples_per_s"] > 0 for w in rows.values()) and rows["now"]["speedup"] > 0
    report(result)


def test_own_pixel_bound_holds_and_the_occlusion_filter_decides_as_before(world):
    """The hull bound is never below a car's pixels rendered alone, and the stats that skip the second
    render for cars the bound already passes give the occlusion filter the same answer for every car."""
    from augment.edit.edit import _own_pixels, car_stats, own_pixels_bound
    from augment.edit.scene import posed_vertices, render_scene

    source = ApolloSceneSource(world, split="train")
    checked = skipped = 0
    for index in range(len(source)):
        scene = source.scene(index)
        H, W = scene.size
        state = render_scene(scene)
        full = car_stats(scene, state, own_pixels_min=1)
        fast = car_stats(scene, state, own_pixels_min=1, visible_fraction=0.6)
        for car, a, b in zip(scene.cars, full, fast, strict=True):
            P = posed_vertices(car)
            if (P[:, 2] < 0.05).any():
                continue
            p = P @ scene.K.T
            own = _own_pixels(car, scene.K, H, W)
            assert own <= own_pixels_bound(p[:, 0] / p[:, 2], p[:, 1] / p[:, 2], H, W)
            occluded = [s.own_pixels > 0 and s.visible_pixels < 0.6 * s.own_pixels for s in (a, b)]
            assert occluded[0] == occluded[1]
            checked += 1
            skipped += a.own_pixels != b.own_pixels
    assert checked >= 6 and skipped >= 1  # the shortcut was taken and checked
