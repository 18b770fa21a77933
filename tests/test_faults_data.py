"""Every annotation value is checked before a C library sees it; training skips and counts, evaluation
refuses up front. Real damaged files: NaN polygons, cut RLE strings, truncated JPEGs, bad car_poses and
camera files, fractional face indices."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from datamodules.apollocar3d import (
    ApolloCar3DTree,
    ApolloDataError,
    load_car_model,
    load_car_poses,
    read_image,
    read_kaggle_intrinsics,
)
from datamodules.augmented import LabelledDataset, vus_coco_set
from datamodules.vus_coco import VUSCocoDataset, check_segmentation, encode_mask, rle_string_counts
from tests.faults import noise_image, write_jpeg, write_png

H, W = 40, 60


def _mask(y0=5, y1=25, x0=10, x1=40) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def _coco(tmp_path, n_images=2) -> dict:
    """A valid VUS COCO file with ``n_images`` PNG images and two cars each."""
    images, anns = [], []
    for i in range(1, n_images + 1):
        write_png(tmp_path / f"im{i}.png", noise_image(H, W, seed=i))
        images.append({"id": i, "file_name": f"im{i}.png", "width": W, "height": H})
        for j, m in enumerate((_mask(), _mask(28, 38, 5, 20))):
            anns.append(
                {
                    "id": 10 * i + j,
                    "image_id": i,
                    "category_id": 1 + j,
                    "bbox": [10.0, 5.0, 30.0, 20.0],
                    "area": int(m.sum()),
                    "iscrowd": 0,
                    "segmentation": encode_mask(m),
                    "segmentation_part": encode_mask(m & _mask(5, 10, 10, 20)) if j else [],
                    "states": [0] * 12 if not j else [1] + [0] * 11,
                }
            )
    return {
        "images": images,
        "annotations": anns,
        "categories": [{"id": 1, "name": "car"}, {"id": 2, "name": "car_uncommon"}, {"id": 3, "name": "person"}],
    }


def _write(tmp_path, doc, name="vus.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


NAN_POLYGON = [[10.0, 5.0, float("nan"), 5.0, 40.0, 25.0, 10.0, 25.0]]


@pytest.mark.parametrize(
    ("field", "value", "reason"),
    [
        ("segmentation", NAN_POLYGON, "non-finite value (nan) at index 2"),
        ("segmentation", [[10, 5, 1e9, 5, 40, 25]], "far outside the 60x40 image"),
        ("segmentation", [[10, 5, 40, 5]], "3 points"),
        ("segmentation", [[10, 5, "a", 5, 40, 25]], "list of numbers"),
        ("segmentation", {"size": [H, W], "counts": [H * W - 1]}, "cover 2399 pixels"),
        ("segmentation", {"size": [H + 1, W], "counts": [H * W]}, "!= image size"),
        ("segmentation_part", {"size": [H, W], "counts": "\x01\x02garbage"}, "outside the RLE alphabet"),
        ("bbox", [1, 2, float("inf"), 3], "width and height must be finite"),
        ("bbox", [1, 2, 3], "[x, y, width, height]"),
        ("keypoints", [1.0] * 48, "17x3 = 51"),
        ("keypoints", [1.0, 1.0, 7] * 17, "visibility flags"),
        ("keypoints", [1.0, 1.0, 2] * 16 + [5e6, 1.0, 2], "labelled keypoints has coordinates"),
        ("keypoints", [1.0, 1.0, 2] * 16 + [float("nan"), 1.0, 0], "non-finite value (nan)"),
        ("category_id", 9, "not one of the file's categories"),
        ("category_id", "1", "must be an integer"),
        ("states", [0, 1, 2] + [0] * 9, "0/1"),
        ("area", "big", "finite number"),
        ("interaction", {"vehicle": 1, "part": "wing", "label": "get_in"}, "'part' must be one of"),
    ],
)
def test_evaluation_refuses_bad_annotation_naming_file_id_and_field(tmp_path, field, value, reason):
    doc = _coco(tmp_path)
    doc["annotations"][1][field] = value
    path = _write(tmp_path, doc)
    with pytest.raises(ApolloDataError) as ei:
        vus_coco_set(path)
    msg = str(ei.value)
    assert msg.startswith(f"{path}: annotation 11 field '{field}'"), msg
    assert reason in msg


def test_unlabelled_keypoints_may_lie_anywhere_finite(tmp_path):
    doc = _coco(tmp_path)
    doc["annotations"][1]["keypoints"] = [10.0, 10.0, 2] * 16 + [-9e5, 3e6, 0]  # behind the camera, unlabelled
    ds = VUSCocoDataset(_write(tmp_path, doc), strict=True)
    assert ds[0].instances[1].keypoints.shape == (17, 3)


def test_missing_required_field_and_unknown_image(tmp_path):
    doc = _coco(tmp_path)
    del doc["annotations"][0]["segmentation"]
    doc["annotations"][2]["image_id"] = 99
    path = _write(tmp_path, doc)
    with pytest.raises(ApolloDataError, match=r"annotation 10 field 'segmentation': required field is missing"):
        VUSCocoDataset(path, strict=True)
    ds = VUSCocoDataset(path)
    assert ds.skipped == {"bad_annotation": 2}
    assert [a["id"] for a in ds.anns[1]] == [11] and [a["id"] for a in ds.anns[2]] == [21]


def test_training_skips_and_counts_bad_annotations_keeping_the_rest(tmp_path):
    doc = _coco(tmp_path)
    good = VUSCocoDataset(_write(tmp_path, doc, "good.json"))[0]
    bad = copy.deepcopy(doc)
    bad["annotations"][0]["segmentation"] = NAN_POLYGON
    bad["annotations"][3]["segmentation"] = {"size": [H, W], "counts": encode_mask(_mask())["counts"][:5]}
    ds = VUSCocoDataset(_write(tmp_path, bad))
    assert ds.skipped == {"bad_annotation": 2}
    s0, s1 = ds[0], ds[1]
    assert [i.extra["id"] for i in s0.instances] == [11] and [i.extra["id"] for i in s1.instances] == [20]
    np.testing.assert_array_equal(s0.instances[0].mask, good.instances[1].mask)
    np.testing.assert_array_equal(s0.instances[0].part_mask, good.instances[1].part_mask)


def test_cut_rle_string_would_decode_to_another_mask_but_is_refused(tmp_path):
    rle = encode_mask(_mask())
    cut = {"size": [H, W], "counts": rle["counts"][: len(rle["counts"]) // 2]}
    # pycocotools alone decodes it without a word: the runs it was given stop short of H x W, and the
    # pixels past them are whatever its output buffer held (not a reproducible mask to compare with).
    assert sum(rle_string_counts(cut["counts"])) < H * W
    mask_utils.decode({"size": [H, W], "counts": cut["counts"].encode()})  # no error raised
    assert "RLE" in check_segmentation(cut, H, W)


def test_rle_string_decoder_matches_pycocotools():
    rng = np.random.default_rng(0)
    for _ in range(30):
        m = rng.random((H, W)) < rng.uniform(0.05, 0.95)
        rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        runs = rle_string_counts(rle["counts"].decode())
        assert sum(runs) == H * W
        flat = np.repeat(np.arange(len(runs)) % 2, runs).astype(bool)
        np.testing.assert_array_equal(flat, m.T.reshape(-1))


def test_bad_image_entry_and_categories(tmp_path):
    doc = _coco(tmp_path)
    doc["images"][0]["width"] = 0
    path = _write(tmp_path, doc)
    with pytest.raises(ApolloDataError, match=r"image 1 field 'width': must be a positive integer"):
        VUSCocoDataset(path, strict=True)
    ds = VUSCocoDataset(path)
    assert len(ds) == 1 and ds.skipped == {"bad_image_entry": 1}  # its annotations go with it
    doc = _coco(tmp_path)
    doc["categories"] = [{"id": "car"}]
    with pytest.raises(ApolloDataError, match=r"categories\[0\]"):
        VUSCocoDataset(_write(tmp_path, doc))


def test_truncated_image_refused_by_eval_skipped_and_counted_by_training(tmp_path):
    doc = _coco(tmp_path, n_images=3)
    for im in doc["images"]:
        im["file_name"] = im["file_name"].replace(".png", ".jpg")
    for i in (1, 2, 3):
        write_jpeg(tmp_path / f"im{i}.jpg", noise_image(H, W, seed=i))
    data = (tmp_path / "im2.jpg").read_bytes()
    (tmp_path / "im2.jpg").write_bytes(data[: len(data) // 2])
    path = _write(tmp_path, doc)
    eval_set = vus_coco_set(path)  # the annotations are fine; the image fails when read
    with pytest.raises(ApolloDataError, match=r"im2\.jpg: unreadable image \(truncated JPEG"):
        eval_set[1]
    train = LabelledDataset(VUSCocoDataset(path))
    _, target = train[(0, 1)]
    assert target["sample_stats"] == {"skipped/unreadable_image": 1}
    assert train.dataset.skipped["unreadable_image"] == 1
    assert train.dataset[1].image_id == 3  # the next readable image stands in
    _, t0 = train[(0, 0)]
    assert "sample_stats" not in t0


def test_apollo_read_image_is_the_strict_reader(tmp_path):
    p = tmp_path / "a.jpg"
    data = write_jpeg(p, noise_image(96, 128))
    p.write_bytes(data[:-300])
    with pytest.raises(ApolloDataError, match=rf"{p}: unreadable image \(truncated JPEG"):
        read_image(p)


# --------------------------------------------------------------------------------------------- ApolloCar3D


def test_car_poses_non_numeric_area_names_file_car_and_field(tmp_path):
    p = tmp_path / "img.json"
    p.write_text(json.dumps([{"car_id": 2, "pose": [0, 0, 0, 0, 0, 10], "area": "12x"}]))
    with pytest.raises(ApolloDataError, match=rf"{p}: car 0: field 'area' must be a finite number"):
        load_car_poses(p)
    p.write_text(json.dumps([{"car_id": 2.5, "pose": [0, 0, 0, 0, 0, 10]}]))
    with pytest.raises(ApolloDataError, match=r"car 0: field 'car_id' must be an integer, got 2.5"):
        load_car_poses(p)
    p.write_text(json.dumps([{"car_id": 2, "pose": [0, 0, 0, 0, 0, 10], "visible_rate": float("nan")}]))
    with pytest.raises(ApolloDataError, match=r"field 'visible_rate'"):
        load_car_poses(p)


def test_fractional_face_index_refused(tmp_path):
    p = tmp_path / "m.json"
    doc = {"car_type": "2x", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], "faces": [[1, 2, 3], [1, 2, 4]]}
    p.write_text(json.dumps(doc))
    assert load_car_model(p).faces.tolist() == [[0, 1, 2], [0, 1, 3]]
    doc["faces"][1][2] = 1.5
    p.write_text(json.dumps(doc))
    with pytest.raises(ApolloDataError, match=rf"{p}: field 'faces' must hold integer vertex indices, got 1.5"):
        load_car_model(p)


def _tree(tmp_path, cam_text: str | None, poses_doc=None):
    root = tmp_path / "tree"
    (root / "images").mkdir(parents=True)
    (root / "car_poses").mkdir()
    for k in ("a", "b"):
        write_jpeg(root / "images" / f"{k}.jpg", noise_image(H, W))
        doc = poses_doc if (k == "b" and poses_doc is not None) else [{"car_id": 2, "pose": [0, 0, 0, 0, 0, 10]}]
        (root / "car_poses" / f"{k}.json").write_text(json.dumps(doc))
    (root / "car_models_json").mkdir()
    model = {"car_type": "2x", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[1, 2, 3]]}
    from datamodules.apollo_models import APOLLO_CAR_MODELS

    (root / "car_models_json" / f"{APOLLO_CAR_MODELS[2][0]}.json").write_text(json.dumps(model))
    if cam_text is not None:
        (root / "camera").mkdir()
        (root / "camera" / "Camera_5.cam").write_text(cam_text)
    return root


@pytest.mark.parametrize(("cam", "field"), [("0 2305 1686 1354", "fx"), ("2304 inf 1686 1354", "fy")])
def test_camera_with_zero_or_infinite_focal_length_names_file(tmp_path, cam, field):
    root = _tree(tmp_path, cam)
    with pytest.raises(ApolloDataError, match=rf"Camera_5.cam: focal length {field} must be a finite number > 0"):
        ApolloCar3DTree(root, split="all")
    k = tmp_path / "camera_intrinsic.txt"
    k.write_text("fx = 2304.5;\nfy = 0;\ncx = 1686.2;\ncy = 1354.9;\n")
    with pytest.raises(ApolloDataError, match=rf"{k}: focal length fy"):
        read_kaggle_intrinsics(k)


def test_tree_skips_image_with_bad_car_poses_and_keeps_the_rest(tmp_path):
    root = _tree(tmp_path, "2304.5 2305.9 1686.2 1354.9", poses_doc=[{"car_id": 2, "pose": [0] * 6, "area": "x"}])
    tree = ApolloCar3DTree(root, split="all")
    assert [s.image_id for s in tree.samples] == ["a"] and tree.skipped == {"bad_car_poses": 1}
    with pytest.raises(ApolloDataError, match=r"b\.json: car 0: field 'area'"):
        ApolloCar3DTree(root, split="all", strict=True)


def test_every_dataset_image_goes_through_the_strict_reader(tmp_path):
    """Instance-id PNGs (Cityscapes/KITTI) and ApolloCar3D ignore masks: a cut file is refused by name."""
    import cv2

    from datamodules.apollocar3d import ApolloCar3DTree
    from datamodules.instance_png import _read_ids

    ids = np.zeros((H, W), np.uint16)
    ids[5:20, 5:30] = 26001
    p = tmp_path / "ids.png"
    assert cv2.imwrite(str(p), ids)
    assert _read_ids(p).max() == 26001
    p.write_bytes(p.read_bytes()[:-30])
    with pytest.raises(ApolloDataError, match=rf"{p}: unreadable image \(truncated PNG.*\(instance id image\)"):
        _read_ids(p)
    root = _tree(tmp_path, "2304.5 2305.9 1686.2 1354.9")
    (root / "ignore_mask").mkdir()
    mask = root / "ignore_mask" / "a.jpg"
    data = write_jpeg(mask, noise_image(H, W))
    mask.write_bytes(data[: len(data) // 2])
    tree = ApolloCar3DTree(root, split="all")
    with pytest.raises(ApolloDataError, match=rf"{mask}: unreadable image \(truncated JPEG.*\(ignore mask\)"):
        tree.load_ignore_mask(tree.samples[0])


def test_part_annotation_fractional_face_index_refused():
    from augment.parts import PartAnnotationError, parse_parts

    doc = {
        "format": "vusnet-parts/1",
        "model": "m",
        "frame": {"front": [0, 0, 1], "left": [1, 0, 0], "up": [0, -1, 0]},
        "parts": {"headlight_left": {"kind": "semantic", "faces": [1, 2.0, 3]}},
    }
    assert parse_parts(doc, "m.json").parts["headlight_left"].faces.tolist() == [1, 2, 3]
    doc["parts"]["headlight_left"]["faces"] = [1, 2, 1.5]
    with pytest.raises(PartAnnotationError, match=r"m\.json: parts\.headlight_left\.faces: .*integer.*got 1\.5"):
        parse_parts(doc, "m.json")
