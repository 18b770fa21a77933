"""People in detection targets: keypoints and interaction rows from samples (augmented and VUS COCO),
left/right parts under a flip, cars-only targets unchanged."""

from __future__ import annotations

import numpy as np
import torch

from augment.vocab import INTERACTION_LABELS, MOVABLE_PARTS
from datamodules.sample import Instance, Sample, to_tensors
from datamodules.transforms import hflip
from datamodules.vus_coco import VUSCocoDataset, write_vus_coco

H, W = 40, 60


def _mask(x0, y0, x1, y1):
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def _sample(vehicle_ref: dict) -> Sample:
    kp = np.zeros((17, 3), np.float32)
    kp[0] = [5.0, 6.0, 2.0]
    record = {**vehicle_ref, "part": "door_fl", "label": "get_out"}
    person = Instance(3, _mask(2, 2, 10, 30), keypoints=kp, extra={"interaction": record})
    cars = [
        Instance(1, _mask(20, 5, 40, 20), extra={"id": 11}),
        Instance(2, _mask(40, 10, 58, 35), extra={"id": 12}),
    ]
    bystander = Instance(3, _mask(50, 0, 55, 8), keypoints=np.zeros((17, 3), np.float32))
    return Sample(np.zeros((H, W, 3), np.uint8), [cars[0], person, cars[1], bystander], image_id=4)


def test_targets_carry_keypoints_and_interaction_rows():
    for ref in ({"vehicle_index": 2}, {"vehicle": 12}):  # augmented data / VUS-format COCO
        _, t = to_tensors(_sample(ref), keep_categories=(1, 2, 3))
        assert t["labels"].tolist() == [1, 3, 2, 3]
        assert t["keypoints"].shape == (4, 17, 3) and t["keypoints"][1, 0].tolist() == [5.0, 6.0, 2.0]
        assert not t["keypoints"][[0, 2]].any()
        get_out, door_fl = INTERACTION_LABELS.index("get_out"), MOVABLE_PARTS.index("door_fl")
        assert t["interactions"].tolist() == [[1, 2, get_out, door_fl]]  # the bystander has none
        assert t["interactions"].dtype == torch.int64


def test_cars_only_targets_have_no_person_keys():
    _, t = to_tensors(_sample({"vehicle_index": 2}), keep_categories=(1, 2))
    assert t["labels"].tolist() == [1, 2]
    assert "keypoints" not in t and "interactions" not in t


def test_record_of_a_dropped_vehicle_is_left_out():
    s = _sample({"vehicle_index": 2})
    s.instances[2].mask[:] = False  # the car is cut away (below min_area)
    _, t = to_tensors(s, keep_categories=(1, 2, 3))
    assert t["labels"].tolist() == [1, 3, 3] and t["interactions"].shape == (0, 4)


def test_flip_swaps_the_parts_of_interactions():
    s = hflip(_sample({"vehicle_index": 2}))
    assert s.instances[1].extra["interaction"]["part"] == "door_fr"
    _, t = to_tensors(s, keep_categories=(1, 2, 3))
    assert t["interactions"][0, 3].item() == MOVABLE_PARTS.index("door_fr")
    assert hflip(s).instances[1].extra["interaction"]["part"] == "door_fl"


def test_vus_coco_round_trip_keeps_interactions(tmp_path):
    import cv2

    s = _sample({"vehicle_index": 2})
    s.file_name = "im.png"
    cv2.imwrite(str(tmp_path / "im.png"), s.image)
    write_vus_coco([s], tmp_path / "vus.json")
    back = VUSCocoDataset(tmp_path / "vus.json")[0]
    _, t = to_tensors(back, keep_categories=(1, 2, 3))
    _, t0 = to_tensors(s, keep_categories=(1, 2, 3))
    assert torch.equal(t["interactions"], t0["interactions"])
    assert torch.equal(t["keypoints"], t0["keypoints"])
