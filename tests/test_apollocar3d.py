import json
import pickle

import cv2
import numpy as np
import pytest

from datamodules.apollocar3d import (
    ApolloCar3DTree,
    ApolloDataError,
    CarModel,
    CarPose,
    KagglePKUTree,
    load_car_model,
    load_car_poses,
    read_image,
    read_keypoints,
    save_car_model,
    save_car_poses,
)
from tests.conftest import write_json


def test_real_json_models_load_with_zero_based_faces(apollo_shared):
    for p in sorted((apollo_shared / "car_models_json").glob("*.json")):
        m = load_car_model(p)
        raw = json.loads(p.read_text())
        assert m.name == p.stem and m.car_type == raw["car_type"]
        assert m.vertices.dtype == np.float64 and m.vertices.shape == (len(raw["vertices"]), 3)
        assert m.faces.dtype == np.int64 and m.faces.min() == 0 and m.faces.max() == len(raw["vertices"]) - 1
        np.testing.assert_array_equal(m.faces, np.asarray(raw["faces"]) - 1)
        assert 2900 <= len(m.vertices) <= 5800


def test_real_old_pickle_loads(apollo_shared):
    m = load_car_model(apollo_shared / "renderer_test_mesh.pkl")
    assert m.vertices.shape == (3811, 3) and m.faces.shape == (4999, 3)
    assert m.faces.min() == 0 and m.faces.max() == 3810


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("echo pwned > /tmp/vusnet_pwned",))


def test_crafted_pickle_is_refused(tmp_path):
    p = tmp_path / "evil.pkl"
    p.write_bytes(pickle.dumps({"vertices": _Evil(), "faces": np.zeros((1, 3))}, protocol=2))
    with pytest.raises(ApolloDataError, match=r"evil\.pkl.*refus.*posix.system|evil\.pkl.*refus"):
        load_car_model(p)
    import os

    assert not os.path.exists("/tmp/vusnet_pwned")


def test_model_errors_name_file_and_field(tmp_path):
    bad = write_json(tmp_path / "m.json", {"car_type": "2x", "vertices": [[0, 0, 0]] * 3, "faces": [[1, 2, 4]]})
    with pytest.raises(ApolloDataError, match=r"m\.json.*'faces'.*out of range.*1\.\.3"):
        load_car_model(bad)
    with pytest.raises(ApolloDataError, match=r"nan\.json.*'vertices'.*NaN"):
        load_car_model(
            write_json(tmp_path / "nan.json", {"vertices": [[0, 0, float("nan")]] * 3, "faces": [[1, 2, 3]]})
        )
    with pytest.raises(ApolloDataError, match="unknown car model format"):
        load_car_model(tmp_path / "m.obj")


def test_model_json_roundtrip(tmp_path):
    m = CarModel("x", np.random.default_rng(0).normal(size=(10, 3)), np.array([[0, 1, 2], [3, 4, 9]]), "SUV")
    save_car_model(m, tmp_path / "x.json")
    m2 = load_car_model(tmp_path / "x.json")
    np.testing.assert_allclose(m2.vertices, m.vertices, atol=1e-6)
    np.testing.assert_array_equal(m2.faces, m.faces)
    assert m2.car_type == "SUV"


def test_real_poses_load(apollo_shared):
    files = sorted((apollo_shared / "car_poses").glob("*.json"))
    assert len(files) == 25
    cars = load_car_poses(files[0])
    raw = json.loads(files[0].read_text())
    assert [c.car_id for c in cars] == [r["car_id"] for r in raw]
    np.testing.assert_array_equal(cars[0].pose, raw[0]["pose"])
    assert cars[0].visible_rate == raw[0]["visible_rate"]


def test_nan_pose_error_names_file_and_car(tmp_path):
    p = write_json(
        tmp_path / "img.json",
        [{"car_id": 2, "pose": [0, 0, 0, 1, 2, 3]}, {"car_id": 2, "pose": [0, 0, float("nan"), 1, 2, 3]}],
    )
    with pytest.raises(ApolloDataError, match=r"img\.json: car 1: field 'pose' contains NaN"):
        load_car_poses(p)


def _make_tree(root, model_path, n_images=4, split_style="short", bad=None):
    """A minimal ApolloCar3D tree (full-release layout under train/) with real or given models."""
    (root / "car_models_json").mkdir(parents=True)
    (root / "car_models_json" / "biaozhi-liangxiang.json").write_bytes(model_path.read_bytes())
    d = root / "train"
    ids = [f"180116_0000{i}_Camera_5" for i in range(n_images)]
    for i, image_id in enumerate(ids):
        img = np.full((27, 34, 3), 40 * i, np.uint8)
        (d / "images").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(d / "images" / f"{image_id}.jpg"), img)
        cars = [{"car_id": 2, "pose": [0.15, 0.1, -3.1, 1.0, 3.0, 12.0 + i], "area": 100, "visible_rate": 1.0}]
        write_json(d / "car_poses" / f"{image_id}.json", cars)
        kp = d / "keypoints" / image_id
        kp.mkdir(parents=True)
        (kp / f"{image_id}_0.txt").write_text("0\t10.5\t20.25\n7\t11\t21\n")
    (d / "ignore_mask").mkdir()
    cv2.imwrite(str(d / "ignore_mask" / f"{ids[0]}.jpg"), np.full((27, 34), 255, np.uint8))
    (d / "split").mkdir()
    names = ("train.txt", "val.txt") if split_style == "short" else ("train-list.txt", "validation-list.txt")
    (d / "split" / names[0]).write_text("\n".join(f"{i}.jpg" for i in ids[:-1]) + "\n")
    (d / "split" / names[1]).write_text(f"{ids[-1]}.jpg\n")
    return ids


@pytest.mark.parametrize("split_style", ["short", "full"])
def test_tree_reader(tmp_path, apollo_shared, split_style):
    ids = _make_tree(tmp_path, apollo_shared / "car_models_json" / "biaozhi-liangxiang.json", split_style=split_style)
    train = ApolloCar3DTree(tmp_path, "train")
    val = ApolloCar3DTree(tmp_path, "val")
    assert [s.image_id for s in train] == ids[:-1] and [s.image_id for s in val] == ids[-1:]
    s = train[0]
    assert train.load_image(s).shape == (27, 34, 3)
    assert train.load_ignore_mask(s).all() and train.load_ignore_mask(train[1]) is None
    kps = train.load_keypoints(s)
    np.testing.assert_allclose(kps[0], [[0, 10.5, 20.25], [7, 11, 21]])
    assert train.model(2).name == "biaozhi-liangxiang" and train.model(2).faces.shape == (5000, 3)
    np.testing.assert_allclose(s.K[0, 0], 2304.54786556982)


def test_tree_skips_bad_entries_with_counted_reasons(tmp_path, apollo_shared):
    ids = _make_tree(tmp_path, apollo_shared / "car_models_json" / "biaozhi-liangxiang.json", n_images=5)
    d = tmp_path / "train"
    write_json(d / "car_poses" / f"{ids[0]}.json", [{"car_id": 2, "pose": [0, 0, float("nan"), 0, 0, 1]}])
    write_json(d / "car_poses" / f"{ids[1]}.json", [{"car_id": 77, "pose": [0, 0, 0, 0, 0, 10]}])
    (d / "images" / f"{ids[2]}.jpg").unlink()
    tree = ApolloCar3DTree(tmp_path, "train")
    assert [s.image_id for s in tree] == [ids[3]]
    assert tree.skipped == {"bad_car_poses": 1, "missing_model": 1, "missing_image": 1}
    with pytest.raises(ApolloDataError, match=r"car 0: field 'pose' contains NaN"):
        ApolloCar3DTree(tmp_path, "train", strict=True)
    # A tree-local id table overrides the ApolloCar3D one.
    (tmp_path / "car_models.csv").write_text("id,name,category\n77,biaozhi-liangxiang,2x\n")
    assert ids[1] in [s.image_id for s in ApolloCar3DTree(tmp_path, "train")]


def test_unreadable_image_names_the_file(tmp_path):
    p = tmp_path / "broken.jpg"
    p.write_bytes(b"not a jpeg")
    with pytest.raises(ApolloDataError, match=r"broken\.jpg: unreadable image"):
        read_image(p)


def test_keypoint_errors(tmp_path):
    p = tmp_path / "k.txt"
    p.write_text("70\t1\t2\n")
    with pytest.raises(ApolloDataError, match=r"k\.txt:1: keypoint id must be 0-65"):
        read_keypoints(p)


def test_kaggle_variant(tmp_path, apollo_shared):
    (tmp_path / "car_models_json").mkdir()
    (tmp_path / "car_models_json" / "biaozhi-liangxiang.json").write_bytes(
        (apollo_shared / "car_models_json" / "biaozhi-liangxiang.json").read_bytes()
    )
    (tmp_path / "camera").mkdir()
    (tmp_path / "camera" / "camera_intrinsic.txt").write_text(
        "fx = 2304.5479;\nfy = 2305.8757;\ncx = 1686.2379;\ncy = 1354.9849;\n"
    )
    (tmp_path / "train.csv").write_text(
        "ImageId,PredictionString\n"
        "ID_a,2 0.1 0.2 0.3 1.0 2.0 30.0 2 -0.1 -0.2 -0.3 -1 2 20\n"
        "ID_b,5 0 0 0 0 0 10\n"
        "ID_c,2 0 0 nan 0 0 10\n"
    )
    tree = KagglePKUTree(tmp_path, split="all")
    assert [s.image_id for s in tree] == ["ID_a"]
    assert tree.skipped == {"missing_model": 1, "bad_prediction_string": 1}
    # Kaggle "yaw pitch roll" rotate about camera x, y, z: our [roll, pitch, yaw] order.
    np.testing.assert_allclose(tree[0].cars[0].pose, [0.1, 0.2, 0.3, 1.0, 2.0, 30.0])
    assert tree[0].K[0, 0] == pytest.approx(2304.5479)
    assert tree[0].image_path.name == "ID_a.jpg"


def test_pose_file_roundtrip(tmp_path):
    cars = [CarPose(3, np.array([0.1, 0.2, 0.3, 1, 2, 3.0]), 10.0, 0.5)]
    save_car_poses(cars, tmp_path / "p.json")
    back = load_car_poses(tmp_path / "p.json")
    np.testing.assert_allclose(back[0].pose, cars[0].pose)
    assert back[0].car_id == 3 and back[0].visible_rate == 0.5
