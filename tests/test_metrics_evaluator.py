"""VUSEvaluator: COCO mAP against hand-computed values and pycocotools, backends agree, state match, max IoU."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest
import torch
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from augment.vocab import STATE_ITEMS
from vusnet.metrics import VUSEvaluator, greedy_match
from vusnet.metrics.evaluator import roc_auc

H, W = 64, 96


def box_mask(box, h=H, w=W):
    m = torch.zeros(h, w, dtype=torch.uint8)
    x0, y0, x1, y1 = (int(v) for v in box)
    m[y0:y1, x0:x1] = 1
    return m


def make_target(boxes, labels, states=None, parts=None):
    boxes = torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4)
    n = len(boxes)
    masks = torch.stack([box_mask(b) for b in boxes]) if n else torch.zeros(0, H, W, dtype=torch.uint8)
    part_masks = torch.zeros_like(masks)
    for j, pb in (parts or {}).items():
        part_masks[j] = box_mask(pb)
    st = torch.zeros(n, 12) if states is None else torch.tensor(states, dtype=torch.float32)
    return {
        "boxes": boxes,
        "labels": torch.tensor(labels, dtype=torch.int64),
        "masks": masks,
        "part_masks": part_masks,
        "states": st,
        "image_id": 0,
    }


def make_pred(boxes, labels, scores, states=None, parts=None):
    t = make_target(boxes, labels, states, parts)
    return {
        "boxes": t["boxes"],
        "labels": t["labels"],
        "scores": torch.tensor(scores, dtype=torch.float32),
        "masks": t["masks"][:, None].float() * 0.9,
        "part_masks": t["part_masks"][:, None].float() * 0.9,
        "states": t["states"],
    }


def test_hand_computed_ap():
    # GT: two uncommon cars. Predictions: an exact hit (0.9), a false positive (0.8), and a hit on the
    # second car at IoU 400/480 = 0.833 (0.7). 101-point interpolated AP:
    #   IoU thresholds 0.5..0.8 (7 of 10): recall 0.5 at precision 1, recall 1 at precision 2/3
    #       -> (51 * 1 + 50 * 2/3) / 101
    #   thresholds 0.85..0.95 (3 of 10): only the first car -> 51 / 101
    gt = make_target([[0, 0, 20, 20], [40, 0, 60, 20]], [2, 2])
    pred = make_pred([[0, 0, 20, 20], [70, 40, 90, 60], [40, 0, 60, 24]], [2, 2, 2], [0.9, 0.8, 0.7])
    ev = VUSEvaluator()
    ev.update([pred], [gt])
    m = ev.compute()
    expected = (7 * (51 + 50 * 2 / 3) / 101 + 3 * 51 / 101) / 10
    assert m["bbox_map"] == pytest.approx(expected, abs=1e-6)
    assert m["bbox_map_car_uncommon"] == pytest.approx(expected, abs=1e-6)
    assert np.isnan(m["bbox_map_car"])  # no GT car in common state
    assert m["bbox_map_50"] == pytest.approx((51 + 50 * 2 / 3) / 101, abs=1e-6)
    # Boxes are filled rectangles, so the mask IoUs equal the box IoUs here.
    assert m["segm_map"] == pytest.approx(expected, abs=1e-6)
    # Max IoU over uncommon GT: 1.0 and 0.833 (score threshold 0.5 keeps all three predictions).
    assert m["bbox_max_iou"] == pytest.approx((1.0 + 400 / 480) / 2, abs=1e-6)
    assert m["segm_max_iou"] == pytest.approx((1.0 + 400 / 480) / 2, abs=1e-6)


def _random_case(seed: int, n_images: int = 6):
    rng = np.random.default_rng(seed)
    preds, targets = [], []
    for _ in range(n_images):
        n = int(rng.integers(1, 5))
        xy = rng.uniform(0, [W - 30, H - 30], size=(n, 2))
        wh = rng.uniform(8, 30, size=(n, 2))
        boxes = np.concatenate([xy, xy + wh], 1).round()
        labels = rng.integers(1, 4, size=n)  # 3 = person: must be ignored
        targets.append(make_target(boxes.tolist(), labels.tolist()))
        m = int(rng.integers(0, 6))
        jitter = rng.normal(0, 3, size=(m, 4))
        src = boxes[rng.integers(0, n, size=m)] + jitter
        src[:, 2:] = np.maximum(src[:, 2:], src[:, :2] + 2)
        src = np.clip(src, 0, [W, H, W, H]).round()
        preds.append(
            make_pred(src.tolist(), rng.integers(1, 3, size=m).tolist(), rng.uniform(0, 1, m).round(3).tolist())
        )
    return preds, targets


def _pycocotools_reference(preds, targets, iou_type):
    """Independent COCO evaluation: plain pycocotools on dicts built here (xywh boxes, RLE masks)."""
    from pycocotools import mask as mu

    images, anns, dets = [], [], []
    for i, (p, t) in enumerate(zip(preds, targets, strict=True)):
        images.append({"id": i + 1, "height": H, "width": W})
        for b, lab, m in zip(t["boxes"].tolist(), t["labels"].tolist(), t["masks"].numpy(), strict=True):
            if lab not in (1, 2):
                continue
            rle = mu.encode(np.asfortranarray(m))
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": i + 1,
                    "category_id": lab,
                    "iscrowd": 0,
                    "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]],
                    "area": float(m.sum()),
                    "segmentation": rle,
                }
            )
        for b, lab, s, m in zip(
            p["boxes"].tolist(), p["labels"].tolist(), p["scores"].tolist(), p["masks"].numpy(), strict=True
        ):
            d = {"image_id": i + 1, "category_id": lab, "score": s}
            if iou_type == "bbox":
                d["bbox"] = [b[0], b[1], b[2] - b[0], b[3] - b[1]]
            else:
                d["segmentation"] = mu.encode(np.asfortranarray((m[0] >= 0.5).astype(np.uint8)))
            dets.append(d)
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = {
            "images": images,
            "annotations": anns,
            "categories": [{"id": 1, "name": "car"}, {"id": 2, "name": "car_uncommon"}],
        }
        gt.createIndex()
        ev = COCOeval(gt, gt.loadRes(dets), iou_type)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev.stats


@pytest.mark.parametrize("seed", [0, 1])
def test_equals_pycocotools(seed):
    preds, targets = _random_case(seed)
    ev = VUSEvaluator(backend="pycocotools")
    ev.update(preds, targets)
    m = ev.compute()
    for iou_type in ("bbox", "segm"):
        ref = _pycocotools_reference(preds, targets, iou_type)
        assert m[f"{iou_type}_map"] == pytest.approx(ref[0], abs=1e-12)
        assert m[f"{iou_type}_map_50"] == pytest.approx(ref[1], abs=1e-12)
        assert m[f"{iou_type}_mar_100"] == pytest.approx(ref[8], abs=1e-12)
    assert 0 < m["bbox_map"] < 1


@pytest.mark.parametrize("seed", [0, 3])
def test_backends_agree(seed):
    pytest.importorskip("faster_coco_eval")
    preds, targets = _random_case(seed, n_images=8)

    def left_halves(boxes):  # part masks: the left half of each box
        return torch.stack(
            [box_mask([b[0], b[1], (b[0] + b[2]) / 2, b[3]]) for b in boxes.tolist()]
            or [torch.zeros(0, H, W, dtype=torch.uint8)]
        ).reshape(-1, H, W)

    for p, t in zip(preds, targets, strict=True):
        t["part_masks"] = left_halves(t["boxes"])
        p["part_masks"] = left_halves(p["boxes"])[:, None].float()
    results = {}
    for backend in ("pycocotools", "faster_coco_eval"):
        ev = VUSEvaluator(backend=backend)
        ev.update(preds, targets)
        results[backend] = ev.compute()
    a, b = results["pycocotools"], results["faster_coco_eval"]
    assert set(a) == set(b)
    checked = 0
    for k in a:
        if np.isnan(a[k]):
            assert np.isnan(b[k]), k
        else:
            assert abs(a[k] - b[k]) <= 1e-4, (k, a[k], b[k])
            checked += 1
    assert not np.isnan(a["part_map"]) and checked > 30


def test_state_match_and_recall():
    s_gt = np.zeros((3, 12))
    s_gt[0, [1, 3]] = 1  # uncommon: trunk lifted, door_fr open
    s_gt[1, [6]] = 1  # uncommon: headlight_left_turn
    gt = make_target([[0, 0, 20, 20], [30, 0, 50, 20], [60, 30, 90, 60]], [2, 2, 1], s_gt.tolist())
    s_pr = np.zeros((3, 12))
    s_pr[0, [1]] = 0.9  # misses door_fr -> 11/12 items right
    s_pr[1, [6, 7]] = 0.8  # an extra headlight_right_turn -> 11/12 right
    s_pr[2, [0]] = 0.7  # low-score detection: below score_thresh, so it matches nothing
    pred = make_pred([[0, 0, 20, 20], [31, 0, 50, 20], [60, 30, 90, 60]], [2, 2, 1], [0.95, 0.9, 0.3], s_pr.tolist())
    ev = VUSEvaluator(score_thresh=0.5)
    ev.update([pred], [gt])
    m = ev.compute()
    assert m["state_match"] == pytest.approx(22 / 24)
    assert m["state_match_door_fr_open"] == pytest.approx(0.5)
    assert m["state_match_headlight_right_turn"] == pytest.approx(0.5)
    assert m["state_match_trunk_lifted"] == pytest.approx(1.0)
    assert m["state_recall"] == pytest.approx(1.0)
    assert m["state_recall_all"] == pytest.approx(2 / 3)  # the common car's only detection is below 0.5
    assert set(f"state_match_{s}" for s in STATE_ITEMS) <= set(m)
    assert m["bbox_max_iou_all"] == pytest.approx((1.0 + 19 / 20 + 0.0) / 3)


def test_part_map_perfect_and_empty_gt_part_ignored():
    gt = make_target([[0, 0, 20, 20], [30, 0, 50, 20]], [2, 1], parts={0: [0, 0, 10, 20]})
    pred = make_pred([[0, 0, 20, 20], [30, 0, 50, 20]], [2, 1], [0.9, 0.9], parts={0: [0, 0, 10, 20]})
    ev = VUSEvaluator()
    ev.update([pred], [gt])
    m = ev.compute()
    assert m["part_map"] == pytest.approx(1.0)
    assert m["bbox_map"] == pytest.approx(1.0) and m["segm_map"] == pytest.approx(1.0)
    ev.reset()
    assert ev.images == [] and ev.gt == []


def test_greedy_match_prefers_high_score():
    iou = np.array([[0.6, 0.0], [0.9, 0.55]])
    assert greedy_match(iou, np.array([0.5, 0.9]), 0.5).tolist() == [1, -1]  # GT 1 has IoU 0 with pred 0
    assert greedy_match(iou, np.array([0.9, 0.5]), 0.5).tolist() == [0, 1]
    assert greedy_match(np.zeros((0, 2)), np.zeros(0), 0.5).tolist() == [-1, -1]


def test_merge_equals_single_pass():
    preds, targets = _random_case(5)
    one = VUSEvaluator()
    one.update(preds, targets)
    a, b = VUSEvaluator(), VUSEvaluator()
    a.update(preds[:3], targets[:3])
    b.update(preds[3:], targets[3:])
    a.merge(b.state_dict())
    ra, r1 = a.compute(), one.compute()
    for k in r1:
        assert (np.isnan(ra[k]) and np.isnan(r1[k])) or ra[k] == pytest.approx(r1[k]), k


def test_state_precision_recall_f1_and_all_closed_by_hand():
    # Same cars as test_state_match_and_recall. Matched car_uncommon pairs:
    #   car 0: GT {trunk_lifted, door_fr_open}, predicted {trunk_lifted}  -> TP trunk, FN door_fr
    #   car 1: GT {headlight_left_turn}, predicted {left, right turn}     -> TP left, FP right
    # precision: trunk 1/1, door_fr undefined (nothing predicted), left 1/1, right 0/1
    # recall:    trunk 1/1, door_fr 0/1, left 1/1, right undefined (never set in GT)
    # F1 = 2TP / (2TP + FP + FN): trunk 1, door_fr 0, left 1, right 0; the 8 others undefined -> macro 0.5
    # all-closed predictor over the 2 matched cars: 3 items are set once (1/2 right), 9 never (2/2 right)
    s_gt = np.zeros((3, 12))
    s_gt[0, [1, 3]] = 1
    s_gt[1, [6]] = 1
    gt = make_target([[0, 0, 20, 20], [30, 0, 50, 20], [60, 30, 90, 60]], [2, 2, 1], s_gt.tolist())
    s_pr = np.zeros((3, 12))
    s_pr[0, [1]] = 0.9
    s_pr[1, [6, 7]] = 0.8
    s_pr[2, [0]] = 0.7  # below score_thresh: its FP on bonnet_lifted does not count
    pred = make_pred([[0, 0, 20, 20], [31, 0, 50, 20], [60, 30, 90, 60]], [2, 2, 1], [0.95, 0.9, 0.3], s_pr.tolist())
    ev = VUSEvaluator(score_thresh=0.5)
    ev.update([pred], [gt])
    m = ev.compute()
    assert m["state_precision_trunk_lifted"] == 1.0 and m["state_recall_trunk_lifted"] == 1.0
    assert np.isnan(m["state_precision_door_fr_open"]) and m["state_recall_door_fr_open"] == 0.0
    assert m["state_f1_door_fr_open"] == 0.0
    assert m["state_precision_headlight_right_turn"] == 0.0 and np.isnan(m["state_recall_headlight_right_turn"])
    assert m["state_f1_headlight_right_turn"] == 0.0 and m["state_f1_headlight_left_turn"] == 1.0
    assert np.isnan(m["state_f1_bonnet_lifted"]) and np.isnan(m["state_precision_bonnet_lifted"])
    assert m["state_f1"] == pytest.approx(0.5)
    assert m["state_match_all_closed"] == pytest.approx((9 + 3 * 0.5) / 12)
    assert m["state_match"] == pytest.approx(22 / 24)  # unchanged beside the new keys
    for kind in ("precision", "recall", "f1"):
        assert set(f"state_{kind}_{s}" for s in STATE_ITEMS) <= set(m)


def test_all_closed_predictor_scores_its_floor_and_f1_zero():
    # Two images; the prediction is the all-closed vector on every car, so its match rate is the floor.
    s_gt = np.zeros((2, 12))
    s_gt[0, [2, 10]] = 1  # door_fl_open, taillight_stop
    s_gt[1, [2]] = 1
    gt = make_target([[0, 0, 20, 20], [30, 0, 50, 20]], [2, 2], s_gt.tolist())
    pred = make_pred([[0, 0, 20, 20], [30, 0, 50, 20]], [2, 2], [0.9, 0.9], np.zeros((2, 12)).tolist())
    ev = VUSEvaluator()
    ev.update([pred, pred], [gt, gt])
    m = ev.compute()
    # 4 matched cars: door_fl set on all 4 (0/4 right), taillight_stop on 2 (2/4), 10 items never set
    assert m["state_match_all_closed"] == pytest.approx((0 + 0.5 + 10) / 12)
    assert m["state_match"] == pytest.approx(m["state_match_all_closed"])
    assert m["state_f1_door_fl_open"] == 0.0 and m["state_recall_door_fl_open"] == 0.0
    assert m["state_f1"] == 0.0  # the two items that occur, both F1 0
    # A perfect prediction on the same cars: F1 1, match 1, the floor unchanged.
    ev.reset()
    perfect = make_pred([[0, 0, 20, 20], [30, 0, 50, 20]], [2, 2], [0.9, 0.9], s_gt.tolist())
    ev.update([perfect, perfect], [gt, gt])
    m = ev.compute()
    assert m["state_f1"] == 1.0 and m["state_match"] == 1.0
    assert m["state_match_all_closed"] == pytest.approx(10.5 / 12)


def test_state_confusion_merges():
    preds, targets = _random_case(5)
    rng = np.random.default_rng(3)
    for p, t in zip(preds, targets, strict=True):  # random set items on GT and predictions
        t["states"] = torch.as_tensor(rng.random(t["states"].shape) < 0.3, dtype=torch.float32)
        p["states"] = torch.as_tensor(rng.random(p["states"].shape), dtype=torch.float32)
    one = VUSEvaluator(score_thresh=0.0)
    one.update(preds, targets)
    a, b = VUSEvaluator(score_thresh=0.0), VUSEvaluator(score_thresh=0.0)
    a.update(preds[:2], targets[:2])
    b.update(preds[2:], targets[2:])
    a.merge(b.state_dict())
    for k in ("tp", "fp", "fn"):
        assert a.state_confusion[k].tolist() == one.state_confusion[k].tolist()
    assert one.state_confusion["tp"].sum() > 0 and one.state_confusion["fn"].sum() > 0
    ra, r1 = a.compute(), one.compute()
    assert ra["state_f1"] == pytest.approx(r1["state_f1"]) and 0 < r1["state_f1"] < 1


def test_roc_auc_by_hand():
    # positives 0.35, 0.8 against negatives 0.1, 0.4: 3 of the 4 pairs ordered right
    assert roc_auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == pytest.approx(0.75)
    assert roc_auc([0.3, 0.3, 0.3], [0, 1, 1]) == pytest.approx(0.5)  # ties count 1/2
    assert roc_auc([0.9, 0.1], [0, 1]) == 0.0 and roc_auc([0.1, 0.9], [0, 1]) == 1.0
    assert np.isnan(roc_auc([0.2, 0.4], [1, 1])) and np.isnan(roc_auc([], []))
    rng = np.random.default_rng(0)
    s, y = rng.random(200), rng.random(200) < 0.3
    pairs = (s[y][:, None] > s[~y][None]).mean()  # no ties in continuous draws
    assert roc_auc(s, y) == pytest.approx(pairs)


def test_gt_box_part_iou_and_state_auc_by_hand():
    # Two uncommon cars with parts and one common car; the heads' outputs on the GT boxes are given.
    s_gt = np.zeros((3, 12))
    s_gt[0, [1]] = 1  # trunk lifted
    s_gt[1, [2]] = 1  # door_fl open
    gt = make_target(
        [[0, 0, 20, 20], [30, 0, 50, 20], [60, 30, 90, 60]],
        [2, 2, 1],
        s_gt.tolist(),
        parts={0: [0, 0, 10, 20], 1: [30, 0, 40, 10]},
    )
    pred = make_pred([[0, 0, 20, 20]], [2], [0.9])  # the detector's output does not enter gtbox_*
    gt_part = torch.zeros(3, 1, H, W)
    gt_part[0, 0, 0:20, 0:10] = 0.8  # exactly car 0's part: IoU 1
    gt_part[1, 0, 0:10, 30:50] = 0.8  # twice car 1's part: IoU 1/2
    gt_part[2, 0, :, :] = 0.9  # the common car is not scored
    states = np.full((3, 12), 0.2)
    states[0, 1] = 0.9  # trunk: its positive ranks first -> AUC 1
    states[1, 2] = 0.1  # door_fl: its positive ranks last -> AUC 0
    pred["gt_box_part_masks"], pred["gt_box_states"] = gt_part, torch.tensor(states, dtype=torch.float32)
    # The box classifier's uncommon share: car 0 above the common car, car 1 below it -> AUC 1/2.
    pred["gt_box_uncommon"] = torch.tensor([0.7, 0.2, 0.4])
    ev = VUSEvaluator(state_thresh=0.5)
    ev.update([pred], [gt])
    m = ev.compute()
    assert m["gtbox_part_iou"] == pytest.approx(0.75)
    assert m["gtbox_part_hit50"] == pytest.approx(1.0)
    assert m["gtbox_part_iou_whole_car"] == pytest.approx((0.5 + 0.25) / 2)  # the car mask taken as the part
    assert m["gtbox_state_auc_trunk_lifted"] == 1.0 and m["gtbox_state_auc_door_fl_open"] == 0.0
    assert np.isnan(m["gtbox_state_auc_bonnet_lifted"])  # never set on an uncommon car
    assert m["gtbox_state_auc"] == pytest.approx(0.5)
    assert m["gtbox_state_f1"] == pytest.approx(0.5)  # trunk found (F1 1), door_fl missed (F1 0)
    assert m["gtbox_uncommon_auc"] == pytest.approx(0.5)
    ranked = VUSEvaluator()
    ranked.update([{**pred, "gt_box_uncommon": torch.tensor([0.7, 0.6, 0.4])}], [gt])
    assert ranked.compute()["gtbox_uncommon_auc"] == 1.0
    # The figures survive a merge, and a row count that does not match the targets is refused.
    a = VUSEvaluator(state_thresh=0.5)
    a.merge(ev.state_dict())
    assert a.compute()["gtbox_part_iou"] == pytest.approx(0.75)
    assert a.compute()["gtbox_uncommon_auc"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="gt_box_uncommon.*2 rows for 3 target instances"):
        VUSEvaluator().update([{**pred, "gt_box_uncommon": torch.tensor([0.7, 0.2])}], [gt])
    pred["gt_box_states"] = pred["gt_box_states"][:2]
    with pytest.raises(ValueError, match="gt_box_states.*2 rows for 3 target instances"):
        VUSEvaluator().update([pred], [gt])


def test_no_gt_box_keys_without_gt_box_predictions():
    preds, targets = _random_case(2)
    ev = VUSEvaluator()
    ev.update(preds, targets)
    assert not [k for k in ev.compute() if k.startswith("gtbox_")]
