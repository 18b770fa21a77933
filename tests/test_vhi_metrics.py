"""VHIEvaluator (HICO-DET rule) and PersonEvaluator against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from augment.vocab import INTERACTION_LABELS, MOVABLE_PARTS
from vusnet.metrics.vhi import PersonEvaluator, VHIEvaluator, average_precision, box_iou, pair_overlap

GET_IN, GET_OUT, REPAIR = (INTERACTION_LABELS.index(n) for n in ("get_in", "get_out", "repair_engine"))
DOOR_FL, DOOR_FR, BONNET = (MOVABLE_PARTS.index(n) for n in ("door_fl", "door_fr", "bonnet"))
C = len(INTERACTION_LABELS)
PERSON = [0.0, 0.0, 10.0, 10.0]
VEHICLE = [20.0, 0.0, 40.0, 10.0]


def gt(pairs):
    """pairs: [(person box, vehicle box, label, part)]."""
    return {
        "person_boxes": torch.tensor([p[0] for p in pairs], dtype=torch.float32).reshape(-1, 4),
        "vehicle_boxes": torch.tensor([p[1] for p in pairs], dtype=torch.float32).reshape(-1, 4),
        "labels": torch.tensor([p[2] for p in pairs], dtype=torch.int64),
        "parts": torch.tensor([p[3] for p in pairs], dtype=torch.int64),
    }


def pred(pairs):
    """pairs: [(person box, vehicle box, {label: score}, part)]; other classes score 0."""
    scores = np.zeros((len(pairs), C))
    for i, (_, _, s, _) in enumerate(pairs):
        for c, v in s.items():
            scores[i, c] = v
    return {
        "person_boxes": np.asarray([p[0] for p in pairs], dtype=np.float64).reshape(-1, 4),
        "vehicle_boxes": np.asarray([p[1] for p in pairs], dtype=np.float64).reshape(-1, 4),
        "scores": scores,
        "parts": np.asarray([p[3] for p in pairs], dtype=np.int64),
    }


def run(images):
    ev = VHIEvaluator()
    for p, g in images:
        ev.process([pred(p)], [gt(g)])
    return ev.evaluate()


def test_iou_and_pair_overlap():
    assert box_iou([PERSON], [[0, 0, 10, 5]])[0, 0] == 0.5
    assert box_iou([PERSON], [[20, 20, 30, 30]])[0, 0] == 0.0
    ov = pair_overlap([PERSON], [VEHICLE], [[0, 0, 10, 5]], [VEHICLE])
    assert ov.shape == (1, 1) and ov[0, 0] == 0.5


def test_average_precision_hand_computed():
    # TP, FP, TP over 2 GT: precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1.
    ap, ap11 = average_precision(np.array([True, False, True]), 2)
    assert ap == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)
    assert ap11 == pytest.approx((6 * 1 + 5 * 2 / 3) / 11)
    assert average_precision(np.array([], bool), 3) == (0.0, 0.0)


def test_duplicate_is_a_false_positive():
    # Image 1: two identical detections of its GT pair (0.9, 0.8); image 2: one (0.7).
    m = run(
        [
            (
                [(PERSON, VEHICLE, {GET_IN: 0.9}, DOOR_FL), (PERSON, VEHICLE, {GET_IN: 0.8}, DOOR_FL)],
                [(PERSON, VEHICLE, GET_IN, DOOR_FL)],
            ),
            ([(PERSON, VEHICLE, {GET_IN: 0.7}, DOOR_FL)], [(PERSON, VEHICLE, GET_IN, DOOR_FL)]),
        ]
    )
    assert m["vhi_det_ap_get_in"] == pytest.approx(0.5 + 0.5 * 2 / 3)
    assert m["vhi_det_ap11_get_in"] == pytest.approx((6 + 5 * 2 / 3) / 11)
    assert m["vhi_det_map"] == pytest.approx(m["vhi_det_ap_get_in"])  # the only class with GT
    assert math.isnan(m["vhi_det_ap_get_out"]) and math.isnan(m["vhi_det_ap_repair_engine"])
    # Description: same class (get_in, door_fl), same ranking.
    assert m["vhi_desc_map"] == pytest.approx(m["vhi_det_ap_get_in"])
    assert m["vhi_desc_match"] == 1.0 and m["vhi_pair_recall"] == 1.0


def test_duplicate_does_not_fall_back_to_the_next_gt():
    # Two GT pairs of the same class; both detections overlap GT A best (GT B at overlap 0.5 with the
    # second): HICO-DET counts the second as a duplicate, not as a match of B.
    person_b = [0.0, 0.0, 10.0, 5.0]
    m = run(
        [
            (
                [(PERSON, VEHICLE, {GET_IN: 0.9}, DOOR_FL), (PERSON, VEHICLE, {GET_IN: 0.8}, DOOR_FL)],
                [(PERSON, VEHICLE, GET_IN, DOOR_FL), (person_b, VEHICLE, GET_IN, DOOR_FL)],
            )
        ]
    )
    # TP, FP over 2 GT: precision 1, 1/2 at recall 1/2, 1/2.
    assert m["vhi_det_ap_get_in"] == pytest.approx(0.5)


def test_class_mismatch():
    # The pair is found, but scored for get_out (no GT of get_out) and low for get_in.
    m = run([([(PERSON, VEHICLE, {GET_OUT: 0.9, GET_IN: 0.1}, DOOR_FL)], [(PERSON, VEHICLE, GET_IN, DOOR_FL)])])
    assert m["vhi_det_ap_get_in"] == 1.0  # its only get_in detection is the TP, however low its score
    assert math.isnan(m["vhi_det_ap_get_out"])
    assert m["vhi_desc_match"] == 0.0 and m["vhi_desc_match_interaction"] == 0.0
    assert m["vhi_desc_match_part"] == 1.0 and m["vhi_pair_recall"] == 1.0
    # With a second image where a get_out pair exists, the get_out mistake costs get_out's AP.
    m = run(
        [
            ([(PERSON, VEHICLE, {GET_OUT: 0.9, GET_IN: 0.1}, DOOR_FL)], [(PERSON, VEHICLE, GET_IN, DOOR_FL)]),
            ([(PERSON, VEHICLE, {GET_OUT: 0.5}, DOOR_FL)], [(PERSON, VEHICLE, GET_OUT, DOOR_FL)]),
        ]
    )
    # get_out: FP (0.9, image 1), TP (0.5, image 2) over 1 GT; get_in: TP first (0.1 vs 0.0 in image 2).
    assert m["vhi_det_ap_get_out"] == pytest.approx(0.5)
    assert m["vhi_det_ap_get_in"] == 1.0
    assert m["vhi_det_map"] == pytest.approx(0.75)


@pytest.mark.parametrize("height,expected", [(5.0, 1.0), (4.9, 0.0)])
def test_overlap_exactly_at_the_threshold(height, expected):
    # Person box IoU 50/100 = 0.5 (counts) or 49/100 = 0.49 (does not); vehicle exact.
    m = run([([([0, 0, 10, height], VEHICLE, {GET_IN: 0.9}, DOOR_FL)], [(PERSON, VEHICLE, GET_IN, DOOR_FL)])])
    assert m["vhi_det_map"] == expected
    assert m["vhi_pair_recall"] == expected


def test_image_without_gt_adds_false_positives():
    m = run(
        [
            ([(PERSON, VEHICLE, {GET_IN: 0.5}, DOOR_FL)], [(PERSON, VEHICLE, GET_IN, DOOR_FL)]),
            ([(PERSON, VEHICLE, {GET_IN: 0.95}, DOOR_FL)], []),  # no GT: its detection is a FP ranked first
        ]
    )
    assert m["vhi_det_ap_get_in"] == pytest.approx(0.5)
    assert m["vhi_det_ap11_get_in"] == pytest.approx(0.5)
    assert m["vhi_desc_match"] == 1.0  # the image without GT adds no GT pair


def test_class_without_detections():
    # repair_engine has GT in image 2, which has no predicted pair at all: its AP is 0 and counts in the mean.
    m = run(
        [
            ([(PERSON, VEHICLE, {GET_IN: 0.9}, DOOR_FL)], [(PERSON, VEHICLE, GET_IN, DOOR_FL)]),
            ([], [(PERSON, VEHICLE, REPAIR, BONNET)]),
        ]
    )
    assert m["vhi_det_ap_get_in"] == 1.0
    # image 1's pair is a repair_engine detection (score 0) without GT there: FP; no TP -> AP 0.
    assert m["vhi_det_ap_repair_engine"] == 0.0
    assert m["vhi_det_map"] == pytest.approx(0.5)
    assert m["vhi_desc_map"] == pytest.approx(0.5)  # (get_in, door_fl) 1, (repair_engine, bonnet) 0
    assert m["vhi_desc_match"] == 0.5 and m["vhi_pair_recall"] == 0.5
    # Nothing predicted anywhere: every class with GT has AP 0.
    m = run([([], [(PERSON, VEHICLE, GET_IN, DOOR_FL)])])
    assert m["vhi_det_map"] == 0.0 and m["vhi_desc_map"] == 0.0 and m["vhi_desc_match"] == 0.0
    # No GT anywhere: NaN, not 0.
    m = run([([(PERSON, VEHICLE, {GET_IN: 0.9}, DOOR_FL)], [])])
    assert math.isnan(m["vhi_det_map"]) and math.isnan(m["vhi_desc_map"]) and math.isnan(m["vhi_desc_match"])


def test_description_needs_the_part():
    m = run([([(PERSON, VEHICLE, {GET_IN: 0.9}, DOOR_FR)], [(PERSON, VEHICLE, GET_IN, DOOR_FL)])])
    assert m["vhi_det_map"] == 1.0
    assert m["vhi_desc_map"] == 0.0  # class (get_in, door_fl) has GT and no detection with that part
    assert m["vhi_desc_match"] == 0.0 and m["vhi_desc_match_interaction"] == 1.0 and m["vhi_desc_match_part"] == 0.0


def test_description_match_is_greedy_by_score():
    far_person, far_vehicle = [100.0, 100.0, 110.0, 110.0], [120.0, 100.0, 140.0, 110.0]
    m = run(
        [
            (
                [(PERSON, VEHICLE, {GET_IN: 0.9}, DOOR_FL), (PERSON, VEHICLE, {GET_OUT: 0.8}, DOOR_FL)],
                [(PERSON, VEHICLE, GET_IN, DOOR_FL), (far_person, far_vehicle, GET_OUT, DOOR_FL)],
            )
        ]
    )
    # The 0.9 pair takes the near GT (correct); the 0.8 one overlaps no other GT; the far GT is missed.
    assert m["vhi_desc_match"] == 0.5 and m["vhi_pair_recall"] == 0.5


def test_prefix_state_dict_and_merge():
    a, b = VHIEvaluator(prefix="vhi_gt"), VHIEvaluator(prefix="vhi_gt")
    a.process([pred([(PERSON, VEHICLE, {GET_IN: 0.9}, DOOR_FL)])], [gt([(PERSON, VEHICLE, GET_IN, DOOR_FL)])])
    b.process([pred([(PERSON, VEHICLE, {GET_IN: 0.95}, DOOR_FL)])], [gt([])])
    a.merge(b.state_dict())
    m = a.evaluate()
    assert set(k.split("_")[0] + "_" + k.split("_")[1] for k in m) == {"vhi_gt"}
    assert m["vhi_gt_det_ap_get_in"] == pytest.approx(0.5)
    with pytest.raises(KeyError, match="scores"):
        a.process([{"person_boxes": np.zeros((0, 4))}], [gt([])])


def _person_target(kp):
    return {
        "boxes": torch.tensor([[10.0, 10.0, 30.0, 60.0], [40.0, 10.0, 90.0, 40.0]]),
        "labels": torch.tensor([3, 1]),
        "keypoints": torch.tensor(kp, dtype=torch.float32),
    }


def test_person_evaluator():
    rng = np.random.default_rng(0)
    kp = np.zeros((2, 17, 3))
    kp[0, :, 0] = rng.uniform(10, 30, 17)
    kp[0, :, 1] = rng.uniform(10, 60, 17)
    kp[0, :, 2] = 2
    target = _person_target(kp)
    exact = {
        "boxes": target["boxes"].clone(),
        "labels": torch.tensor([3, 1]),
        "scores": torch.tensor([0.9, 0.8]),
        "keypoints": torch.tensor(kp, dtype=torch.float32),
    }
    ev = PersonEvaluator()
    ev.process([exact], [target])
    m = ev.evaluate()
    assert m["person_bbox_map"] == pytest.approx(1.0) and m["kp_map"] == pytest.approx(1.0)
    # Keypoints far off: box AP stays, keypoint AP drops to 0.
    wrong = {**exact, "keypoints": exact["keypoints"] + torch.tensor([25.0, 0.0, 0.0])}
    ev.reset()
    ev.process([wrong], [target])
    m = ev.evaluate()
    assert m["person_bbox_map"] == pytest.approx(1.0) and m["kp_map"] == 0.0
    # No person GT: NaN.
    ev.reset()
    no_person = {"boxes": torch.tensor([[40.0, 10.0, 90.0, 40.0]]), "labels": torch.tensor([1])}
    ev.process([exact], [no_person])
    m = ev.evaluate()
    assert math.isnan(m["person_bbox_map"]) and math.isnan(m["kp_map"])


def test_chance_floor_is_the_expected_ap_of_random_scores():
    # One GT get_in pair and 4 predicted pairs of which one overlaps it: with random scores the true pair's
    # rank r is uniform on 1..4 and AP = 1 / r, so the expected mAP (get_in is the only class with GT) is
    # (1 + 1/2 + 1/3 + 1/4) / 4.
    far = [[100.0 + 20 * k, 0.0, 110.0 + 20 * k, 10.0] for k in range(3)]
    pairs = [(PERSON, VEHICLE, {GET_IN: 0.9}, DOOR_FL)] + [(f, VEHICLE, {GET_IN: 0.1}, DOOR_FL) for f in far]
    images = [(pairs, [(PERSON, VEHICLE, GET_IN, DOOR_FL)])]
    ev = VHIEvaluator(chance_draws=2000)
    ev.process([pred(images[0][0])], [gt(images[0][1])])
    m = ev.evaluate()
    assert m["vhi_det_map"] == 1.0  # the learned score ranks the true pair first
    assert m["vhi_det_map_chance"] == pytest.approx((1 + 1 / 2 + 1 / 3 + 1 / 4) / 4, abs=0.02)
    # The floor depends on the pairs, not on their scores: the same pairs scored the other way round.
    worse = [(p[0], p[1], {GET_IN: 1.0 - p[2][GET_IN]}, p[3]) for p in pairs]
    ev2 = VHIEvaluator(chance_draws=2000)
    ev2.process([pred(worse)], [gt(images[0][1])])
    m2 = ev2.evaluate()
    assert m2["vhi_det_map"] == pytest.approx(0.25) and m2["vhi_det_map_chance"] == m["vhi_det_map_chance"]
    # No draws: not computed.
    ev0 = VHIEvaluator(chance_draws=0)
    ev0.process([pred(pairs)], [gt(images[0][1])])
    assert math.isnan(ev0.evaluate()["vhi_det_map_chance"])
