"""VHI building blocks: interaction pattern, pose vector, pair builder, pair labels, negative sampling."""

from __future__ import annotations

import pytest
import torch

from augment.vocab import INTERACTION_LABELS, MOVABLE_PARTS
from vusnet.models.vhi_pairs import (
    NEG_PER_POS,
    build_pairs,
    gt_pairs,
    interaction_pattern,
    pair_targets,
    pattern_frame,
    pose_vector,
    sample_pairs,
)

PERSON = torch.tensor([[0.0, 0.0, 10.0, 20.0]])
VEHICLE = torch.tensor([[10.0, 0.0, 30.0, 20.0]])


def test_pattern_scales_the_longer_side_and_centres_the_shorter():
    # Union 30 x 20: scale 64/30, the 20-pixel height covers 42.67 rows with 10.67 rows of padding each side.
    xs, ys = pattern_frame(PERSON, VEHICLE)
    assert xs[0, 0] == pytest.approx(0.5 * 30 / 64) and xs[0, -1] == pytest.approx(30 - 0.5 * 30 / 64)
    assert ys[0, 0] == pytest.approx((0.5 - (64 - 20 * 64 / 30) / 2) * 30 / 64)
    pat = interaction_pattern(PERSON, VEHICLE)
    assert pat.shape == (1, 2, 64, 64) and pat.dtype == torch.float32
    person, vehicle = pat[0, 0], pat[0, 1]
    rows = person.any(1).nonzero().flatten()
    assert (rows.min().item(), rows.max().item()) == (11, 52)  # 11 padding rows above, 11 below
    assert torch.equal(person.any(1), vehicle.any(1))
    cols_p = person.any(0).nonzero().flatten()
    cols_v = vehicle.any(0).nonzero().flatten()
    # Column c is the person's when its centre (c + 0.5) * 30/64 < 10, i.e. c <= 20.
    assert (cols_p.min().item(), cols_p.max().item()) == (0, 20)
    assert (cols_v.min().item(), cols_v.max().item()) == (21, 63)
    assert person[11:53, :21].all() and vehicle[11:53, 21:].all()
    # Pixels belong to the box or not: binary, and the two boxes tile the union here.
    assert set(pat.unique().tolist()) <= {0.0, 1.0}
    assert ((person + vehicle)[11:53] == 1).all()


def test_pattern_is_invariant_to_translation_and_scale():
    shift = torch.tensor([[100.0, 40.0, 100.0, 40.0]])
    a = interaction_pattern(PERSON, VEHICLE)
    b = interaction_pattern(PERSON * 3 + shift, VEHICLE * 3 + shift)
    assert torch.equal(a, b)


def test_part_channel_is_warped_with_the_vehicle_box():
    m = 28
    left_half = torch.zeros(1, m, m)
    left_half[0, :, : m // 2] = 1.0
    pat = interaction_pattern(PERSON, VEHICLE, left_half)
    assert pat.shape == (1, 3, 64, 64)
    part, vehicle = pat[0, 2], pat[0, 1]
    assert (part <= vehicle).all()  # inside the vehicle box only
    # The part is the vehicle's left half: image x in [10, 20) -> pattern columns 21..42.
    cols = part.any(0).nonzero().flatten()
    assert 21 <= cols.min().item() <= 22 and 41 <= cols.max().item() <= 42
    assert part[11:53, 23:41].all() and not part[:, 44:].any() and not part[:11].any()
    # A full mask is exactly the vehicle channel; an empty one is empty.
    full = interaction_pattern(PERSON, VEHICLE, torch.ones(1, m, m))
    assert torch.equal(full[0, 2], full[0, 1])
    assert not interaction_pattern(PERSON, VEHICLE, torch.zeros(1, m, m))[0, 2].any()


def test_pose_vector_is_box_relative_with_unseen_keypoints_zeroed():
    box = torch.tensor([[10.0, 20.0, 30.0, 60.0]])
    kp = torch.zeros(1, 17, 3)
    kp[0, 0] = torch.tensor([10.0, 20.0, 2.0])  # top-left corner -> (0, 0)
    kp[0, 1] = torch.tensor([30.0, 60.0, 1.0])  # bottom-right, occluded but labelled -> (1, 1)
    kp[0, 2] = torch.tensor([20.0, 30.0, 2.0])  # -> (0.5, 0.25)
    kp[0, 3] = torch.tensor([50.0, 0.0, 2.0])  # outside the box -> clamped (1, 0)
    kp[0, 4] = torch.tensor([20.0, 30.0, 0.0])  # not seen -> zeros
    v = pose_vector(kp, box)
    assert v.shape == (1, 34)
    assert v[0, :10].tolist() == [0.0, 0.0, 1.0, 1.0, 0.5, 0.25, 1.0, 0.0, 0.0, 0.0]
    assert (v >= 0).all() and (v <= 1).all()
    assert not v[0, 10:].any()  # keypoints 5..16 have v = 0


def test_build_pairs_caps_people_and_vehicles_by_score():
    ps = torch.arange(20, dtype=torch.float32)  # the last 15 people score highest
    vs = torch.tensor([0.5, 0.9, 0.1])
    pi, vi = build_pairs(ps, vs)
    assert len(pi) == 15 * 3
    assert set(pi.tolist()) == set(range(5, 20)) and set(vi.tolist()) == {0, 1, 2}
    assert pi[:3].tolist() == [5, 5, 5] and vi[:3].tolist() == [0, 1, 2]  # person-major, index order
    pi, vi = build_pairs(torch.rand(30), torch.rand(40))
    assert len(pi) == 15 * 15 and len(set(zip(pi.tolist(), vi.tolist(), strict=True))) == 225
    pi, vi = build_pairs(torch.zeros(0), vs)
    assert len(pi) == 0 and len(vi) == 0
    pi, vi = build_pairs(torch.rand(3), torch.rand(2), max_people=1, max_vehicles=1)
    assert len(pi) == 1


def _target():
    boxes = torch.tensor(
        [[0.0, 0.0, 10.0, 20.0], [10.0, 0.0, 30.0, 20.0], [50.0, 0.0, 60.0, 20.0], [60.0, 0.0, 90.0, 20.0]]
    )
    get_in, remove = INTERACTION_LABELS.index("get_in"), INTERACTION_LABELS.index("remove_luggage")
    door, trunk = MOVABLE_PARTS.index("door_fl"), MOVABLE_PARTS.index("trunk")
    # Person 0 gets in car 1 (door_fl); person 2 removes luggage from car 3 (trunk).
    inter = torch.tensor([[0, 1, get_in, door], [2, 3, remove, trunk]])
    return {"boxes": boxes, "labels": torch.tensor([3, 1, 3, 2]), "interactions": inter}, (get_in, remove, door, trunk)


def test_gt_pairs_and_pair_targets():
    target, (get_in, remove, door, trunk) = _target()
    gt = gt_pairs(target)
    assert gt["person_boxes"].shape == (2, 4) and gt["labels"].tolist() == [get_in, remove]
    boxes = target["boxes"]
    # All four person x vehicle pairs of the image.
    pi, vi = torch.tensor([0, 0, 2, 2]), torch.tensor([1, 3, 1, 3])
    labels, parts = pair_targets(boxes[pi], boxes[vi], gt)
    assert labels.shape == (4, len(INTERACTION_LABELS))
    assert labels[0].nonzero().flatten().tolist() == [get_in] and labels[3].nonzero().flatten().tolist() == [remove]
    assert not labels[1].any() and not labels[2].any()
    assert parts.tolist() == [door, -1, -1, trunk]
    # A detected person box at overlap 0.5 still labels the pair; at 0.45 it does not.
    half = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    assert pair_targets(half, boxes[1:2], gt)[0].any()
    less = torch.tensor([[0.0, 0.0, 10.0, 9.0]])
    assert not pair_targets(less, boxes[1:2], gt)[0].any()
    # No interaction records: every pair is a negative.
    empty = gt_pairs({"boxes": boxes})
    labels, parts = pair_targets(boxes[pi], boxes[vi], empty)
    assert not labels.any() and (parts == -1).all()


def test_sample_pairs_keeps_positives_and_the_documented_ratio_of_negatives():
    labels = torch.zeros(100, 5)
    labels[[3, 40], 0] = 1
    g = torch.Generator().manual_seed(0)
    keep = sample_pairs(labels, generator=g)
    assert {3, 40} <= set(keep.tolist())
    assert len(keep) == 2 + NEG_PER_POS * 2
    assert torch.equal(keep, torch.sort(keep).values) and len(set(keep.tolist())) == len(keep)
    # No positive: neg_per_pos negatives; fewer negatives than the ratio: all of them.
    assert len(sample_pairs(torch.zeros(10, 5), generator=g)) == NEG_PER_POS
    few = torch.zeros(4, 5)
    few[:3, 1] = 1
    assert sample_pairs(few, generator=g).tolist() == [0, 1, 2, 3]
    # Same generator state, same draw.
    a = sample_pairs(labels, generator=torch.Generator().manual_seed(5))
    b = sample_pairs(labels, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a, b)
