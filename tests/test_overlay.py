"""augment.overlay: the one drawer of instances, and its three users."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from augment.overlay import COLOURS, PART_COLOUR, draw_instances, state_text, xywh_to_xyxy
from augment.vocab import CATEGORY_CAR, CATEGORY_CAR_UNCOMMON, CATEGORY_PERSON, NUM_STATES


def _scene():
    image = np.full((60, 80, 3), 100, np.uint8)
    car = np.zeros((60, 80), bool)
    car[10:30, 5:35] = True
    part = np.zeros_like(car)
    part[12:18, 8:20] = True
    other = np.zeros_like(car)
    other[40:55, 50:75] = True
    states = np.zeros((2, NUM_STATES), np.float32)
    states[0, 1] = 1.0  # trunk_lifted
    return image, car, part, other, states


def test_masks_are_blended_in_the_category_colours():
    image, car, part, other, states = _scene()
    out = draw_instances(
        image,
        [[5, 10, 34, 29], [50, 40, 74, 54]],
        [CATEGORY_CAR_UNCOMMON, CATEGORY_CAR],
        masks=[car, other],
        part_masks=[part, np.zeros_like(part)],
        states=states,
        alpha=0.5,
    )
    assert out.dtype == np.uint8 and out.shape == image.shape
    assert not np.shares_memory(out, image) and (image == 100).all()
    # inside the car, off its box edge and its part: 0.5 grey + 0.5 red
    np.testing.assert_array_equal(out[25, 25], np.round(0.5 * 100 + 0.5 * np.array(COLOURS[CATEGORY_CAR_UNCOMMON])))
    # the part on top of the car colour, at 0.6
    inner = np.round(0.5 * 100 + 0.5 * np.array(COLOURS[CATEGORY_CAR_UNCOMMON]))
    np.testing.assert_array_equal(out[15, 14], np.round(0.4 * inner + 0.6 * np.array(PART_COLOUR)))
    np.testing.assert_array_equal(out[47, 60], np.round(0.5 * 100 + 0.5 * np.array(COLOURS[CATEGORY_CAR])))
    # the box outline in the category colour, background untouched
    np.testing.assert_array_equal(out[54, 62], COLOURS[CATEGORY_CAR])
    np.testing.assert_array_equal(out[2, 78], [100, 100, 100])


def test_people_get_their_skeleton_and_caption():
    image = np.full((120, 120, 3), 100, np.uint8)
    kp = np.zeros((17, 3))
    kp[5] = [40, 40, 2]  # left shoulder, visible
    kp[7] = [40, 80, 2]  # left elbow, visible
    kp[6] = [80, 40, 1]  # right shoulder, hidden by a car
    bare = draw_instances(image, [[10, 10, 110, 110]], [CATEGORY_PERSON])
    out = draw_instances(image, [[10, 10, 110, 110]], [CATEGORY_PERSON], keypoints=[kp], captions=["get_in (door_fl)"])
    assert (out[60, 40] > 230).all() and (bare[60, 40] == 100).all()  # limb 5-7 drawn white (anti-aliased)
    np.testing.assert_array_equal(out[40, 80], [255, 140, 0])  # hidden keypoint orange
    assert (out[:10] != bare[:10]).any()  # caption above the box


def test_state_text_and_box_conversion():
    s = np.zeros(NUM_STATES)
    s[[1, 10]] = [0.9, 0.5]
    assert state_text(s) == "trunk_lifted, taillight_stop"
    assert state_text(s, thresh=0.6) == "trunk_lifted"
    with pytest.raises(ValueError, match="expected 12 items"):
        state_text([1, 0])
    np.testing.assert_array_equal(xywh_to_xyxy([[1, 2, 3, 4]]), [[1, 2, 4, 6]])


def test_inconsistent_inputs_name_the_argument():
    image, car, part, other, states = _scene()
    with pytest.raises(ValueError, match="masks: 1 entries for 2 labels"):
        draw_instances(image, [[0, 0, 1, 1], [0, 0, 1, 1]], [1, 2], masks=[car])
    with pytest.raises(ValueError, match="uint8"):
        draw_instances(image.astype(np.float32), [], [])


def test_tensor_and_world_previews_draw_through_it():
    from datamodules.synthetic.preview import draw_labels
    from vusnet.visualize import draw_instances as draw_tensors

    image, car, part, other, states = _scene()
    ref = draw_instances(image, [[5, 10, 34, 29]], [2], masks=[car], part_masks=[part], states=states[:1])
    t = torch.from_numpy(image).permute(2, 0, 1).float() / 255
    via_tensors = draw_tensors(
        t,
        torch.tensor([[5.0, 10, 34, 29]]),
        torch.tensor([2]),
        torch.from_numpy(car[None]).float(),
        torch.from_numpy(part[None, None]).float(),
        torch.from_numpy(states[:1]),
    )
    np.testing.assert_array_equal(via_tensors, ref)
    from pycocotools import mask as mask_utils

    def enc(m):
        r = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        return {"size": r["size"], "counts": r["counts"].decode()}

    ann = {
        "bbox": [5, 10, 29, 19],
        "category_id": 2,
        "segmentation": enc(car),
        "segmentation_part": enc(part),
        "states": states[0].astype(int).tolist(),
    }
    np.testing.assert_array_equal(draw_labels(image, [ann]), ref)


def test_augment_preview_draws_edited_cars_and_people():
    from types import SimpleNamespace

    from vusnet.cli.augment import draw_labels

    image, car, part, other, states = _scene()
    edited = SimpleNamespace(
        category=CATEGORY_CAR_UNCOMMON, bbox=[5, 10, 30, 20], mask=car, part_mask=part, states=states[0]
    )
    common = SimpleNamespace(
        category=CATEGORY_CAR, bbox=[50, 40, 25, 15], mask=other, part_mask=other, states=states[1]
    )
    kp = np.zeros((17, 3), np.float32)
    person = SimpleNamespace(bbox=[50, 40, 25, 15], mask=other, keypoints=kp, label="get_in", part="door_fl")
    out = draw_labels(image, [edited, common], [person])
    ref = draw_instances(
        image,
        [[5, 10, 35, 30], [50, 40, 75, 55]],
        [CATEGORY_CAR_UNCOMMON, CATEGORY_PERSON],
        masks=[car, other],
        part_masks=[part, np.zeros_like(part)],
        states=np.stack([states[0], np.zeros(NUM_STATES)]),
        keypoints=[None, kp],
        captions=["", "get_in (door_fl)"],
    )
    np.testing.assert_array_equal(out, ref)
    assert draw_labels(image, [common]).tolist() == image.tolist()  # common cars are not drawn
    # A bystander (no interaction record) is captioned as such.
    bystander = SimpleNamespace(bbox=[50, 40, 25, 15], mask=other, keypoints=kp, label=None, part=None)
    ref = draw_instances(
        image,
        [[50, 40, 75, 55]],
        [CATEGORY_PERSON],
        masks=[other],
        part_masks=[np.zeros_like(part)],
        states=np.zeros((1, NUM_STATES)),
        keypoints=[kp],
        captions=["bystander"],
    )
    np.testing.assert_array_equal(draw_labels(image, [common], [bystander]), ref)
