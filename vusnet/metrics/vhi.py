"""Evaluation of VHI parsing (vehicle-human interaction), separate from the model: ``reset / process /
evaluate``.

A *pair* is (person box, vehicle box) with one score per interaction of ``augment.vocab.INTERACTION_LABELS``
and the vehicle part it involves (one of ``augment.vocab.MOVABLE_PARTS``). Boxes are ``x0, y0, x1, y1``
pixels (pixel-edge coordinates, IoU = intersection / union of the continuous rectangles, no +1).

Metrics (flat keys, ``<prefix>`` = ``vhi`` for detected boxes, ``vhi_gt`` for pairs built on GT boxes):

- ``<prefix>_det_map``: VHI detection mAP by the HICO-DET rule (``VOCevaldet_bboxpair.m``). Per interaction
  class c, every predicted pair of every image is one detection with score ``scores[:, c]``; the detections
  of the split are sorted by score (descending, ties in input order). A detection is a true positive when
  the GT pair of class c in its image that overlaps it best (overlap = min(IoU_person, IoU_vehicle)) has
  overlap >= ``iou_thresh`` (0.5) and is not matched yet; otherwise (no GT of c in that image, best overlap
  below the threshold, or best GT already matched: a duplicate, with no fall-back to the next GT) it is a
  false positive. AP is the all-point interpolated area under precision-recall (VOC 2010+);
  ``<prefix>_det_map_11pt`` uses the 11-point interpolation (VOC 2007). The mean runs over the classes with
  GT in the split (a class with GT but no detections has AP 0; a class without GT is NaN and left out).
  Per class: ``<prefix>_det_ap_<label>``, ``<prefix>_det_ap11_<label>``. ``<prefix>_det_map_chance``: the
  mAP of the same pairs scored by uniform random numbers (mean of ``chance_draws`` seeded draws), the floor
  a learned score must beat: it depends on how many pairs per GT interaction the split holds.
- ``<prefix>_desc_map``: the same rule with description classes ``(interaction, part)``: a pair predicted
  with part p is a detection of class ``(c, p)`` with score ``scores[:, c]``; GT class is the record's
  ``(label, part)``. Mean over the description classes with GT (``<prefix>_desc_map_11pt`` likewise).
- ``<prefix>_desc_match``: description match rate. In each image, predicted pairs in descending order of
  their top score take, greedily, the unmatched GT pair of highest overlap >= ``iou_thresh`` (any class).
  A GT pair's description matches when its pair's top-scoring interaction equals the GT label and its
  predicted part equals the GT part. Rate over all GT pairs (an unmatched GT pair counts as a miss).
  Items separately: ``<prefix>_desc_match_interaction``, ``<prefix>_desc_match_part``; the fraction of GT
  pairs matched by a predicted pair: ``<prefix>_pair_recall``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from augment.vocab import INTERACTION_LABELS, MOVABLE_PARTS

#: Keys of a per-image prediction: (P, 4) person boxes, (P, 4) vehicle boxes, (P, C) interaction scores,
#: (P,) part index into the evaluator's parts (-1: none).
PRED_KEYS = ("person_boxes", "vehicle_boxes", "scores", "parts")
#: Keys of a per-image ground truth: (G, 4), (G, 4), (G,) label index, (G,) part index.
GT_KEYS = ("person_boxes", "vehicle_boxes", "labels", "parts")


def _np(x, dtype) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 4) x (M, 4) xyxy boxes -> (N, M) IoU of the continuous rectangles (0 where the union is empty)."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    area_a = (a[:, 2] - a[:, 0]).clip(0) * (a[:, 3] - a[:, 1]).clip(0)
    area_b = (b[:, 2] - b[:, 0]).clip(0) * (b[:, 3] - b[:, 1]).clip(0)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def pair_overlap(person_a, vehicle_a, person_b, vehicle_b) -> np.ndarray:
    """(N, M) overlap of pairs: ``min(IoU(person_a, person_b), IoU(vehicle_a, vehicle_b))``."""
    return np.minimum(box_iou(person_a, person_b), box_iou(vehicle_a, vehicle_b))


def average_precision(tp: np.ndarray, npos: int) -> tuple[float, float]:
    """(all-point AP, 11-point AP) of detections already sorted by descending score.

    ``tp`` (D,) bool: true positive flags in that order; ``npos``: number of GT (> 0).
    All-point: area under the precision envelope (precision made monotone from the right) over recall.
    11-point: mean over recall thresholds 0, 0.1, ..., 1 of the highest precision at recall >= threshold.
    """
    tp = np.asarray(tp, bool)
    if tp.size == 0:
        return 0.0, 0.0
    ctp = np.cumsum(tp)
    cfp = np.cumsum(~tp)
    recall = ctp / float(npos)
    precision = ctp / np.maximum(ctp + cfp, np.finfo(np.float64).eps)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    step = np.where(mrec[1:] != mrec[:-1])[0]
    ap = float(np.sum((mrec[step + 1] - mrec[step]) * mpre[step + 1]))
    ap11 = 0.0
    for t in np.linspace(0.0, 1.0, 11):
        above = precision[recall >= t - 1e-12]
        ap11 += (float(above.max()) if above.size else 0.0) / 11.0
    return ap, ap11


def match_detections(
    scores: np.ndarray, image_index: np.ndarray, overlaps: list[np.ndarray], num_gt: list[int], thresh: float
) -> np.ndarray:
    """True-positive flags of one class's detections by the HICO-DET rule, in descending score order.

    Args:
        scores: (D,) detection scores. image_index: (D,) image of each detection.
        overlaps: per detection, (G_i,) overlaps with the GT pairs of that class in its image.
        num_gt: per image, the number of GT pairs of that class.
    Returns:
        (D,) bool, ordered by descending score (stable: ties keep the input order).
    """
    order = np.argsort(-np.asarray(scores, np.float64), kind="stable")
    matched = [np.zeros(n, bool) for n in num_gt]
    tp = np.zeros(len(order), bool)
    for rank, d in enumerate(order):
        ov = overlaps[d]
        if ov.size == 0:
            continue
        j = int(np.argmax(ov))
        seen = matched[image_index[d]]
        if ov[j] >= thresh and not seen[j]:
            seen[j] = True
            tp[rank] = True
    return tp


def _finite_mean(aps: list[tuple[float, float]]) -> tuple[float, float]:
    """Mean AP and mean 11-point AP over the classes that have GT (finite AP); NaN when none has."""
    kept = [a for a in aps if np.isfinite(a[0])]
    if not kept:
        return float("nan"), float("nan")
    return float(np.mean([a[0] for a in kept])), float(np.mean([a[1] for a in kept]))


class VHIEvaluator:
    """VHI detection mAP, description mAP and description match rate (see the module docstring).

    Args:
        labels: interaction names (class order of the predicted scores), default ``INTERACTION_LABELS``.
        parts: part names (index space of predicted and GT ``parts``), default ``MOVABLE_PARTS``.
        iou_thresh: pair overlap of a true positive (0.5, HICO-DET).
        prefix: key prefix (``vhi`` detected boxes, ``vhi_gt`` GT boxes).
        chance_draws: draws of random scores averaged in ``<prefix>_det_map_chance``, the mAP that scoring the
            same pairs at random gets (the floor a learned score must beat; 0: not computed, NaN).

    ``process(preds, gts)``: per image a prediction dict of :data:`PRED_KEYS` and a GT dict of
    :data:`GT_KEYS` (tensors or arrays; an image without pairs has zero-length arrays).
    """

    def __init__(
        self,
        labels: Sequence[str] = INTERACTION_LABELS,
        parts: Sequence[str] = MOVABLE_PARTS,
        iou_thresh: float = 0.5,
        prefix: str = "vhi",
        chance_draws: int = 16,
    ):
        self.labels = tuple(labels)
        self.chance_draws = int(chance_draws)
        self.parts = tuple(parts)
        self.iou_thresh = float(iou_thresh)
        self.prefix = prefix
        self.reset()

    def reset(self) -> None:
        self.images: list[dict[str, np.ndarray]] = []

    def state_dict(self) -> dict:
        return {"images": self.images}

    def merge(self, other: dict) -> None:
        self.images += list(other["images"])

    def process(self, preds: Sequence[dict], gts: Sequence[dict]) -> None:
        if len(preds) != len(gts):
            raise ValueError(f"VHIEvaluator.process: {len(preds)} predictions for {len(gts)} ground truths")
        c = len(self.labels)
        for p, g in zip(preds, gts, strict=True):
            missing = [k for k in PRED_KEYS if k not in p] + [k for k in GT_KEYS if k not in g]
            if missing:
                raise KeyError(f"VHIEvaluator.process: missing {missing} (prediction {PRED_KEYS}, GT {GT_KEYS})")
            self.images.append(
                {
                    "p_person": _np(p["person_boxes"], np.float64).reshape(-1, 4),
                    "p_vehicle": _np(p["vehicle_boxes"], np.float64).reshape(-1, 4),
                    "p_scores": _np(p["scores"], np.float64).reshape(-1, c),
                    "p_parts": _np(p["parts"], np.int64).reshape(-1),
                    "g_person": _np(g["person_boxes"], np.float64).reshape(-1, 4),
                    "g_vehicle": _np(g["vehicle_boxes"], np.float64).reshape(-1, 4),
                    "g_labels": _np(g["labels"], np.int64).reshape(-1),
                    "g_parts": _np(g["parts"], np.int64).reshape(-1),
                }
            )

    update = process

    # ------------------------------------------------------------------------------------- evaluate
    def _class_ap(self, det_of, gt_of, overlaps: list[np.ndarray]) -> tuple[float, float]:
        """(AP, 11-point AP) of one class; NaN without GT. ``det_of(image, index)`` -> ((P,) bool: the pairs that
        are detections of the class, (P,) their scores); ``gt_of(image, index)`` -> (G,) bool: the GT pairs of
        the class."""
        scores, image_index, ov, num_gt = [], [], [], []
        for i, (im, pair_ov) in enumerate(zip(self.images, overlaps, strict=True)):
            gsel = gt_of(im, i)
            num_gt.append(int(gsel.sum()))
            dsel, dscore = det_of(im, i)
            for k in np.where(dsel)[0]:
                scores.append(dscore[k])
                image_index.append(i)
                ov.append(pair_ov[k][gsel])
        npos = sum(num_gt)
        if npos == 0:
            return float("nan"), float("nan")
        tp = match_detections(np.asarray(scores), np.asarray(image_index, np.int64), ov, num_gt, self.iou_thresh)
        return average_precision(tp, npos)

    def _det_aps(self, scores: list[np.ndarray], overlaps: list[np.ndarray]) -> list[tuple[float, float]]:
        """(AP, 11-point AP) per interaction class of the pairs scored ``scores`` (per image (P, C))."""
        return [
            self._class_ap(
                lambda im, i, c=c: (np.ones(len(scores[i]), bool), scores[i][:, c]),
                lambda im, i, c=c: im["g_labels"] == c,
                overlaps,
            )
            for c in range(len(self.labels))
        ]

    def evaluate(self) -> dict[str, float]:
        """Flat metric dict (see the module docstring); NaN where a metric has no GT."""
        pre = self.prefix
        out: dict[str, float] = {}
        overlaps = [
            pair_overlap(im["p_person"], im["p_vehicle"], im["g_person"], im["g_vehicle"]) for im in self.images
        ]
        # Detection: one class per interaction.
        per_class = self._det_aps([im["p_scores"] for im in self.images], overlaps)
        for name, (ap, ap11) in zip(self.labels, per_class, strict=True):
            out[f"{pre}_det_ap_{name}"], out[f"{pre}_det_ap11_{name}"] = ap, ap11
        out[f"{pre}_det_map"], out[f"{pre}_det_map_11pt"] = _finite_mean(per_class)
        # Its chance floor: the same pairs, each class scored by independent uniform random numbers.
        rng = np.random.default_rng(0)
        draws = [
            _finite_mean(self._det_aps([rng.random(im["p_scores"].shape) for im in self.images], overlaps))[0]
            for _ in range(self.chance_draws)
        ]
        out[f"{pre}_det_map_chance"] = float(np.mean(draws)) if draws else float("nan")
        # Description: one class per (interaction, part) with GT.
        gt_classes = (zip(im["g_labels"].tolist(), im["g_parts"].tolist(), strict=True) for im in self.images)
        desc = sorted({pair for pairs in gt_classes for pair in pairs})
        daps, daps11 = [], []
        for c, part in desc:
            ap, ap11 = self._class_ap(
                lambda im, i, c=c, part=part: (im["p_parts"] == part, im["p_scores"][:, c]),
                lambda im, i, c=c, part=part: (im["g_labels"] == c) & (im["g_parts"] == part),
                overlaps,
            )
            daps.append(ap)
            daps11.append(ap11)
        out[f"{pre}_desc_map"] = float(np.mean(daps)) if daps else float("nan")
        out[f"{pre}_desc_map_11pt"] = float(np.mean(daps11)) if daps11 else float("nan")
        out.update(self._match_rate(overlaps))
        return out

    compute = evaluate

    def _match_rate(self, overlaps: list[np.ndarray]) -> dict[str, float]:
        pre = self.prefix
        total = matched = both = inter_ok = part_ok = 0
        for im, ov in zip(self.images, overlaps, strict=True):
            g = len(im["g_labels"])
            total += g
            if g == 0 or len(im["p_scores"]) == 0:
                continue
            top = im["p_scores"].max(1)
            taken = np.zeros(g, bool)
            for k in np.argsort(-top, kind="stable"):
                cand = np.where(~taken & (ov[k] >= self.iou_thresh))[0]
                if cand.size == 0:
                    continue
                j = cand[np.argmax(ov[k][cand])]
                taken[j] = True
                matched += 1
                ok_i = int(np.argmax(im["p_scores"][k])) == im["g_labels"][j]
                ok_p = im["p_parts"][k] == im["g_parts"][j]
                inter_ok += int(ok_i)
                part_ok += int(ok_p)
                both += int(ok_i and ok_p)
        nan = float("nan")
        return {
            f"{pre}_desc_match": both / total if total else nan,
            f"{pre}_desc_match_interaction": inter_ok / total if total else nan,
            f"{pre}_desc_match_part": part_ok / total if total else nan,
            f"{pre}_pair_recall": matched / total if total else nan,
        }


class PersonEvaluator:
    """COCO mAP of the detector's people: ``person_bbox_map`` (box AP@[.5:.95] of category person) and
    ``kp_map`` (COCO keypoint AP@[.5:.95] by OKS with COCO's 17 sigmas; ``kp_map_50`` at OKS 0.5).

    GT: the target's instances labelled ``person_label`` (``boxes`` xyxy, ``keypoints`` (N, 17, 3); the OKS
    area is the instance mask's pixel count when ``masks`` are given, else the box area; a person with no
    labelled keypoint (all v = 0) is ignored by the keypoint AP, as in COCO). Predictions: detections
    labelled ``person_label`` with ``scores`` and, for the keypoint AP, ``keypoints`` (n, 17, 3). NaN where
    the split has no GT (``kp_map`` also NaN when the detector predicts no keypoints).
    """

    def __init__(self, person_label: int = 3, backend: str = "pycocotools"):
        self.person_label = int(person_label)
        self.backend = backend
        self.reset()

    def reset(self) -> None:
        self.images: list[dict] = []
        self.gt: list[dict] = []
        self.dt_bbox: list[dict] = []
        self.dt_kp: list[dict] = []
        self.has_kp = False

    def state_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("images", "gt", "dt_bbox", "dt_kp", "has_kp")}

    def merge(self, other: dict) -> None:
        offset = len(self.images)
        for im in other["images"]:
            self.images.append({**im, "id": im["id"] + offset})
        for a in other["gt"]:
            self.gt.append({**a, "id": len(self.gt) + 1, "image_id": a["image_id"] + offset})
        for key in ("dt_bbox", "dt_kp"):
            getattr(self, key).extend({**d, "image_id": d["image_id"] + offset} for d in other[key])
        self.has_kp |= other["has_kp"]

    def process(self, preds: Sequence[dict], targets: Sequence[dict]) -> None:
        for p, t in zip(preds, targets, strict=True):
            self._process_one(p, t)

    update = process

    def _process_one(self, pred: dict, target: dict) -> None:
        image_id = len(self.images) + 1
        self.images.append({"id": image_id})
        labels = _np(target["labels"], np.int64).reshape(-1)
        boxes = _np(target["boxes"], np.float64).reshape(-1, 4)
        n = len(labels)
        kps = _np(target["keypoints"], np.float64).reshape(n, 17, 3) if "keypoints" in target else np.zeros((n, 17, 3))
        masks = target.get("masks")
        for j in np.where(labels == self.person_label)[0]:
            x0, y0, x1, y1 = boxes[j]
            area = float(_np(masks[j], np.float64).sum()) if masks is not None else (x1 - x0) * (y1 - y0)
            self.gt.append(
                {
                    "id": len(self.gt) + 1,
                    "image_id": image_id,
                    "category_id": 1,
                    "bbox": [x0, y0, x1 - x0, y1 - y0],
                    "area": area,
                    "iscrowd": 0,
                    "keypoints": kps[j].reshape(-1).tolist(),
                    "num_keypoints": int((kps[j][:, 2] > 0).sum()),
                }
            )
        p_labels = _np(pred["labels"], np.int64).reshape(-1)
        sel = np.where(p_labels == self.person_label)[0]
        p_boxes = _np(pred["boxes"], np.float64).reshape(-1, 4)
        p_scores = _np(pred["scores"], np.float64).reshape(-1)
        p_kps = _np(pred["keypoints"], np.float64).reshape(-1, 17, 3) if "keypoints" in pred else None
        self.has_kp |= p_kps is not None
        for i in sel:
            x0, y0, x1, y1 = p_boxes[i]
            base = {"image_id": image_id, "category_id": 1, "score": float(p_scores[i])}
            self.dt_bbox.append({**base, "bbox": [x0, y0, x1 - x0, y1 - y0]})
            if p_kps is not None:
                kp = p_kps[i].copy()
                kp[:, 2] = 1.0
                self.dt_kp.append({**base, "keypoints": kp.reshape(-1).tolist()})

    def evaluate(self) -> dict[str, float]:
        from vusnet.metrics.coco import coco_evaluate

        cats = [{"id": 1, "name": "person", "supercategory": "person", "keypoints": [], "skeleton": []}]
        gt = {"images": self.images, "annotations": self.gt, "categories": cats}
        box = coco_evaluate(gt, self.dt_bbox, "bbox", self.backend)
        out = {"person_bbox_map": box["map"], "person_bbox_map_50": box["map_50"]}
        with_kp = [a for a in self.gt if a["num_keypoints"] > 0]
        if not with_kp or not self.has_kp:
            out["kp_map"] = out["kp_map_50"] = float("nan")
        elif not self.dt_kp:
            out["kp_map"] = out["kp_map_50"] = 0.0
        else:
            out["kp_map"], out["kp_map_50"] = keypoint_ap(gt, self.dt_kp)
        return out

    compute = evaluate


def keypoint_ap(gt: dict, dets: list[dict]) -> tuple[float, float]:
    """COCO keypoint (AP@[.5:.95], AP@.5) of ``dets`` against ``gt`` (pycocotools, OKS with COCO sigmas)."""
    import contextlib
    import io

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = {k: list(v) for k, v in gt.items()}
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes([dict(d) for d in dets])
        ev = COCOeval(coco_gt, coco_dt, "keypoints")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return tuple(float(v) if v > -1 else float("nan") for v in ev.stats[:2])
