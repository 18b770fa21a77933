import json

import numpy as np
import pytest
from pycocotools.coco import COCO

from augment.vocab import STATE_INDEX, STATE_ITEMS
from datamodules.augmented import EpochIndexSampler
from datamodules.sample import Instance, Sample, box_from_mask, to_tensors
from datamodules.transforms import hflip, resize
from datamodules.vus_coco import VUSCocoDataset, decode_segmentation, read_states, write_vus_coco


def _sample(H=40, W=60):
    img = np.zeros((H, W, 3), np.uint8)
    img[:, :10] = 255
    m = np.zeros((H, W), bool)
    m[5:20, 2:12] = True
    part = np.zeros((H, W), bool)
    part[5:10, 2:6] = True
    states = np.zeros(12, np.uint8)
    states[STATE_INDEX["door_fl_open"]] = 1
    states[STATE_INDEX["headlight_left_turn"]] = 1
    states[STATE_INDEX["taillight_stop"]] = 1
    kp = np.zeros((17, 3), np.float32)
    kp[5] = [3, 7, 2]  # left shoulder
    inst = Instance(category_id=2, mask=m, part_mask=part, states=states, keypoints=kp)
    return Sample(image=img, instances=[inst], image_id=7, file_name="a.png")


def test_box_from_mask_uses_pixel_edges():
    m = np.zeros((5, 5), bool)
    m[1, 2] = True
    np.testing.assert_array_equal(box_from_mask(m), [2, 1, 3, 2])


def test_flip_mirrors_everything_and_swaps_left_right_states():
    s = _sample()
    f = hflip(s)
    inst, orig = f.instances[0], s.instances[0]
    np.testing.assert_array_equal(inst.mask, orig.mask[:, ::-1])
    np.testing.assert_array_equal(inst.box, box_from_mask(inst.mask))
    np.testing.assert_array_equal(f.image, s.image[:, ::-1])
    on = {STATE_ITEMS[i] for i in np.flatnonzero(inst.states)}
    assert on == {"door_fr_open", "headlight_right_turn", "taillight_stop"}
    assert inst.keypoints[6].tolist() == [60 - 1 - 3, 7, 2]  # left shoulder became the right one
    back = hflip(f)
    np.testing.assert_array_equal(back.instances[0].states, orig.states)
    np.testing.assert_array_equal(back.instances[0].mask, orig.mask)


def test_resize_keeps_masks_boxes_and_parts_consistent():
    s = resize(_sample(), (120, 80))
    inst = s.instances[0]
    assert inst.mask.shape == (80, 120) and inst.part_mask.shape == (80, 120)
    np.testing.assert_array_equal(inst.box, [4, 10, 24, 40])
    assert not (inst.part_mask & ~inst.mask).any()
    image, target = to_tensors(s)
    assert image.shape == (3, 80, 120) and float(image.max()) == 1.0
    assert target["masks"].shape == (1, 80, 120) and target["part_masks"].sum() == inst.part_mask.sum()
    np.testing.assert_array_equal(target["boxes"].numpy()[0], inst.box)
    assert target["states"].shape == (1, 12) and target["labels"].tolist() == [2]


def test_vus_coco_roundtrip_and_pycocotools(tmp_path):
    import cv2

    s = _sample()
    cv2.imwrite(str(tmp_path / "a.png"), s.image)
    s.instances[0].extra = {"car_id": 2, "pose": [0.1, 0, 0, 1, 2, 3]}
    person = Instance(
        category_id=3,
        mask=np.pad(np.ones((5, 3), bool), ((30, 5), (40, 17))),
        keypoints=np.ones((17, 3), np.float32),
        extra={"interaction": {"vehicle_index": 0, "part": "door_fl", "label": "get_in"}},
    )
    s.instances.append(person)
    write_vus_coco([s], tmp_path / "vus.json")
    coco = COCO(str(tmp_path / "vus.json"))
    anns = coco.loadAnns(coco.getAnnIds())
    assert len(anns) == 2 and anns[1]["interaction"]["vehicle"] == anns[0]["id"]
    np.testing.assert_array_equal(coco.annToMask(anns[0]).astype(bool), s.instances[0].mask)
    ds = VUSCocoDataset(tmp_path / "vus.json")
    back = ds[0]
    np.testing.assert_array_equal(back.instances[0].part_mask, s.instances[0].part_mask)
    np.testing.assert_array_equal(back.instances[0].states, s.instances[0].states)
    assert back.instances[1].category_id == 3


def test_release_format_six_states_and_polygons(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "r.jpg"), np.zeros((50, 50, 3), np.uint8))
    doc = {
        "images": [{"id": 1, "file_name": "r.jpg", "width": 50, "height": 50}],
        "categories": [{"id": 1, "name": "car"}, {"id": 2, "name": "car_uncommon"}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 2,
                "bbox": [10, 10, 20, 20],
                "iscrowd": 0,
                "area": 400,
                "segmentation": [[10, 10, 30, 10, 30, 30, 10, 30]],
                "segmentation_part": [[10, 10, 20, 10, 20, 20, 10, 20]],
                "states": [0, 1, 0, 0, 0, 0],
            }
        ],
    }
    (tmp_path / "rel.json").write_text(json.dumps(doc))
    inst = VUSCocoDataset(tmp_path / "rel.json")[0].instances[0]
    assert inst.states.tolist() == [0, 1] + [0] * 10
    assert 350 < inst.mask.sum() < 450 and inst.part_mask.sum() < inst.mask.sum()
    with pytest.raises(ValueError, match="'states' must have 12"):
        read_states([1, 0, 0], "x.json: annotation 3")
    with pytest.raises(ValueError, match="x.json.*undecodable"):
        decode_segmentation({"counts": 5, "size": [2, 2]}, 2, 2, "x.json")


def test_crowd_annotations_are_counted_in_skipped_and_logged_once(tmp_path, caplog):
    import cv2

    cv2.imwrite(str(tmp_path / "r.jpg"), np.zeros((50, 50, 3), np.uint8))
    box = [[10, 10, 30, 10, 30, 30, 10, 30]]
    anns = [
        {
            "id": k + 1,
            "image_id": 1,
            "category_id": 1,
            "bbox": [10, 10, 20, 20],
            "iscrowd": crowd,
            "area": 400,
            "segmentation": box,
        }
        for k, crowd in enumerate((0, 1, 1))
    ]
    doc = {"images": [{"id": 1, "file_name": "r.jpg", "width": 50, "height": 50}], "annotations": anns}
    (tmp_path / "crowd.json").write_text(json.dumps(doc))
    with caplog.at_level("WARNING", logger="datamodules.vus_coco"):
        ds = VUSCocoDataset(tmp_path / "crowd.json")
        ds[0], ds[0]
    assert ds.skipped == {"iscrowd": 2}
    assert [inst.extra["id"] for inst in ds[0].instances] == [1]
    assert sum("iscrowd" in r.getMessage() and "crowd.json" in r.getMessage() for r in caplog.records) == 1


def test_epoch_index_sampler_is_deterministic_and_shards():
    s = EpochIndexSampler(10, shuffle=True, seed=3, num_replicas=1, rank=0)
    s.set_epoch(1)
    a = list(s)
    assert all(e == 1 for e, _ in a) and sorted(i for _, i in a) == list(range(10))
    s2 = EpochIndexSampler(10, shuffle=True, seed=3, num_replicas=1, rank=0)
    s2.set_epoch(1)
    assert list(s2) == a
    s2.set_epoch(2)
    assert list(s2) != a
    parts = [EpochIndexSampler(10, seed=3, num_replicas=3, rank=r) for r in range(3)]
    got = [i for p in parts for _, i in p]
    assert len(got) == 12 and set(got) == set(range(10)) and all(len(p) == 4 for p in parts)
