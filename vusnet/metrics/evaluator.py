"""Evaluator of the VUS network, separate from the model: ``reset / update / compute``.

Metrics (the paper, Sec. "Evaluation Metric"), as flat keys:
  - ``bbox_*``, ``segm_*``: COCO mAP of 2D detection and instance segmentation over the categories car
    and car_uncommon (``bbox_map``, ``bbox_map_50``, ``bbox_map_75``, ..., ``bbox_map_car``,
    ``bbox_map_car_uncommon``); persons and other labels are ignored.
  - ``part_*``: COCO mask mAP of dynamic-part segmentation, a separate evaluation with one category: GT
    are the part masks of ground-truth car_uncommon instances (non-empty ones), detections are the
    predicted part masks of detections labelled car_uncommon, scored by the detection score.
  - ``state_match``: match rate of the state vector (the paper: "the match rate at each binary item
    between prediction state vectors and the ground truth"). Definition used here: every GT car is
    matched to at most one prediction (class-agnostic, score >= ``score_thresh``, box IoU >= ``match_iou``,
    greedy by descending score, each prediction used once). For matched pairs, item k matches when
    ``(pred_state_k >= state_thresh) == gt_state_k``. ``state_match_<item>`` = matched-correct / matched
    over GT car_uncommon instances; ``state_match`` = mean over the 12 items; ``state_match_all`` = the
    same mean over all GT cars (common ones have the all-zero vector). ``state_recall`` = fraction of GT
    car_uncommon instances matched at all (unmatched ones do not enter the match rate).
  - ``state_match_all_closed``: the match rate the all-closed predictor (every item 0) scores on the same
    matched car_uncommon instances: a floor ``state_match`` must beat to show a learnt state head (most
    items of an uncommon car are closed, so the floor is high).
  - ``state_precision_<item>``, ``state_recall_<item>``, ``state_f1_<item>``: detection quality of the
    set ("on"/"open") value of each item over the same matched car_uncommon instances: TP = predicted and
    GT set, FP = predicted set, GT not, FN = GT set, predicted not; precision TP / (TP + FP), recall
    TP / (TP + FN), F1 2TP / (2TP + FP + FN), NaN where the denominator is 0 (e.g. an item never set in
    GT nor predicted). ``state_f1`` is their macro mean over the items with a defined F1 (NaN if none).
    The all-closed predictor scores F1 0 on every item that occurs.
  - ``bbox_max_iou``, ``segm_max_iou``: the paper's "maximum IoU" of its baseline comparison, which
    avoids AP because a detector that cannot tell common from uncommon cars is penalised by detecting
    the (unannotated) common ones: per GT car_uncommon instance, the highest IoU with any prediction
    (class-agnostic, score >= ``score_thresh``), 0 when there is none; mean over those instances.
    ``*_max_iou_all`` averages over all GT cars.
  - ``gtbox_*``: the part and state heads run on the ground-truth boxes (prediction keys
    ``gt_box_part_masks`` (N, 1, H, W) and ``gt_box_states`` (N, S), one row per target instance, from
    ``VUSMaskRCNN.heads_on_boxes``), over GT car_uncommon instances, so that they show what those heads
    learnt whatever the detector finds. ``gtbox_part_iou``: mean IoU of the predicted part mask (>=
    ``mask_thresh``) with the GT part, over instances with a non-empty part; ``gtbox_part_iou_whole_car``:
    the same for the GT car mask taken as the part (a part head must beat it); ``gtbox_part_hit50``: the
    fraction with IoU >= 0.5. ``gtbox_state_auc_<item>``: ROC AUC of the item's probability for set
    against unset (ties count 1/2; 0.5 = no better than chance; NaN unless both occur);
    ``gtbox_state_auc``: their macro mean; ``gtbox_state_f1``: the macro F1 of the set value at
    ``state_thresh`` (as ``state_f1``). ``gtbox_uncommon_auc``: over all GT cars (common and uncommon),
    the ROC AUC of the box classifier's ``P(car_uncommon) / (P(car) + P(car_uncommon))`` on the GT box
    (prediction key ``gt_box_uncommon`` (N,)) for car_uncommon against car: whether the detector's
    car_uncommon class tells the two apart once a car is found (0.5: the class is a coin flip, and its
    AP only follows the car detection).

Memory stays flat over a dataset: masks are RLE-encoded in ``update`` and the per-image matching
(max IoU, state match) is reduced to a few numbers at once.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from pycocotools import mask as mask_utils

from augment.vocab import CATEGORY_CAR, CATEGORY_CAR_UNCOMMON, STATE_ITEMS
from datamodules.vus_coco import encode_mask
from vusnet.metrics.coco import BACKENDS, coco_evaluate

CLASSES = {CATEGORY_CAR: "car", CATEGORY_CAR_UNCOMMON: "car_uncommon"}
PART_CATEGORY = {"id": 1, "name": "dynamic_part"}


def encode_masks(masks: np.ndarray) -> list[dict]:
    """RLE of binary masks (N, H, W) -> N COCO RLE dicts with ``str`` counts (JSON-ready)."""
    return [encode_mask(m) for m in masks]


def xyxy_to_xywh(boxes: np.ndarray) -> np.ndarray:
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4).copy()
    b[:, 2:] -= b[:, :2]
    return b


def greedy_match(iou: np.ndarray, scores: np.ndarray, thresh: float) -> np.ndarray:
    """Match predictions (rows of ``iou`` (P, G)) to GT (columns) greedily by descending score.

    Returns (G,) int64: the matched prediction index per GT, -1 when unmatched (IoU < ``thresh``).
    """
    match = np.full(iou.shape[1], -1, dtype=np.int64)
    if iou.size == 0:
        return match
    taken = np.zeros(iou.shape[1], dtype=bool)
    for p in np.argsort(-scores, kind="stable"):
        cand = np.where(~taken, iou[p], -1.0)
        g = int(np.argmax(cand))
        if cand[g] >= thresh:
            match[g] = p
            taken[g] = True
    return match


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC AUC of ``scores`` (n,) for boolean ``labels`` (n,): the probability that a random positive
    scores above a random negative, ties counting 1/2 (Mann-Whitney U from average ranks); NaN unless both
    classes occur."""
    scores, labels = np.asarray(scores, np.float64).reshape(-1), np.asarray(labels, bool).reshape(-1)
    pos = int(labels.sum())
    neg = len(labels) - pos
    if pos == 0 or neg == 0:
        return float("nan")
    order = np.argsort(scores, kind="stable")
    _, first, counts = np.unique(scores[order], return_index=True, return_counts=True)
    ranks = np.empty(len(scores))
    ranks[order] = np.repeat(first + (counts + 1) / 2.0, counts)  # 1-based, ties get their mean rank
    return float((ranks[labels].sum() - pos * (pos + 1) / 2.0) / (pos * neg))


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """Element-wise ``num / den``, NaN where ``den`` is 0."""
    num, den = np.asarray(num, np.float64), np.asarray(den, np.float64)
    return np.divide(num, den, out=np.full(num.shape, np.nan), where=den > 0)


def _nan_mean(x: np.ndarray) -> float:
    """Mean over the defined (non-NaN) values; NaN if none is."""
    defined = x[~np.isnan(x)]
    return float(defined.mean()) if defined.size else float("nan")


def _mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int((a | b).sum())
    return int((a & b).sum()) / union if union else 0.0


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


class VUSEvaluator:
    """Accumulates predictions and ground truth of a dataset; ``compute()`` returns flat metrics.

    Args:
        backend: ``pycocotools`` or ``faster_coco_eval`` (the COCO numbers agree to 1e-4).
        mask_thresh: probability threshold binarising predicted instance and part masks.
        score_thresh: detections below it are ignored by max-IoU and state matching (not by mAP, which
            ranks all detections).
        match_iou: box IoU for the state-match assignment.
        state_thresh: probability threshold of a predicted state item.
        state_items: names of the state items (default ``augment.vocab.STATE_ITEMS``).

    ``update(preds, targets)``: ``preds`` per image as the network returns them (``boxes`` (n, 4) xyxy,
    ``labels``, ``scores``, ``masks`` (n, 1, H, W) or (n, H, W) probabilities, optional ``part_masks``
    like ``masks`` and ``states`` (n, S)); ``targets`` per image in the DataModule's contract (``boxes``,
    ``labels``, ``masks`` (N, H, W) uint8, optional ``part_masks``, ``states`` (N, S)).
    """

    def __init__(
        self,
        backend: str = "pycocotools",
        mask_thresh: float = 0.5,
        score_thresh: float = 0.5,
        match_iou: float = 0.5,
        state_thresh: float = 0.5,
        state_items: Sequence[str] = STATE_ITEMS,
    ):
        if backend not in BACKENDS:
            raise ValueError(f"metrics.backend: expected one of {BACKENDS}, got {backend!r}")
        self.backend = backend
        self.mask_thresh = mask_thresh
        self.score_thresh = score_thresh
        self.match_iou = match_iou
        self.state_thresh = state_thresh
        self.state_items = tuple(state_items)
        self.reset()

    # ----------------------------------------------------------------------------------------- state
    def reset(self) -> None:
        self.images: list[dict] = []
        self.gt: list[dict] = []
        self.dt_bbox: list[dict] = []
        self.dt_segm: list[dict] = []
        self.gt_part: list[dict] = []
        self.dt_part: list[dict] = []
        self.max_iou: dict[str, list[float]] = {"bbox": [], "segm": [], "bbox_all": [], "segm_all": []}
        s = len(self.state_items)
        self.state_counts = {"uncommon": np.zeros(s, np.int64), "all": np.zeros(s, np.int64)}
        self.state_matched = {"uncommon": 0, "all": 0}
        self.state_total = {"uncommon": 0, "all": 0}
        # Per item over matched car_uncommon instances: true / false positives, false negatives of "set".
        self.state_confusion = {"tp": np.zeros(s, np.int64), "fp": np.zeros(s, np.int64), "fn": np.zeros(s, np.int64)}
        self.has_states = False
        self.has_parts = False
        self.gtbox: dict[str, list] = {
            "part_iou": [],
            "part_iou_car": [],
            "states_p": [],
            "states_g": [],
            "uncommon_p": [],
            "uncommon_g": [],
        }

    def state_dict(self) -> dict:
        """Everything ``update`` accumulated (picklable; merge with :meth:`merge` across processes)."""
        return {
            k: getattr(self, k)
            for k in (
                "images",
                "gt",
                "dt_bbox",
                "dt_segm",
                "gt_part",
                "dt_part",
                "max_iou",
                "state_counts",
                "state_matched",
                "state_total",
                "state_confusion",
                "has_states",
                "has_parts",
                "gtbox",
            )
        }

    def merge(self, other: dict) -> None:
        """Append another evaluator's :meth:`state_dict` (image and annotation ids are renumbered to stay unique)."""
        offset = len(self.images)
        for key in ("images", "gt", "dt_bbox", "dt_segm", "gt_part", "dt_part"):
            for item in other[key]:
                item = dict(item)
                if key == "images":
                    item["id"] += offset
                else:
                    item["image_id"] += offset
                if key in ("gt", "gt_part"):
                    item["id"] = len(getattr(self, key)) + 1
                getattr(self, key).append(item)
        for key in self.max_iou:
            self.max_iou[key] += other["max_iou"][key]
        for key in self.state_counts:
            self.state_counts[key] = self.state_counts[key] + other["state_counts"][key]
            self.state_matched[key] += other["state_matched"][key]
            self.state_total[key] += other["state_total"][key]
        for key in self.state_confusion:
            self.state_confusion[key] = self.state_confusion[key] + other["state_confusion"][key]
        self.has_states |= other["has_states"]
        self.has_parts |= other["has_parts"]
        for key in self.gtbox:
            self.gtbox[key] += other["gtbox"][key]

    # ---------------------------------------------------------------------------------------- update
    def update(self, preds: Sequence[dict], targets: Sequence[dict]) -> None:
        if len(preds) != len(targets):
            raise ValueError(f"update: {len(preds)} predictions for {len(targets)} targets")
        for p, t in zip(preds, targets, strict=True):
            self._update_one(p, t)

    process = update  # detectron2's name

    def _masks(self, x, hw: tuple[int, int]) -> np.ndarray:
        """Binary (n, H, W) uint8 from (n, 1, H, W) / (n, H, W) probabilities or binary masks."""
        m = _np(x)
        if m.size == 0:
            return np.zeros((len(m), *hw), np.uint8)
        if m.ndim == 4:
            m = m[:, 0]
        if m.dtype not in (np.uint8, np.bool_):
            m = m >= self.mask_thresh
        return m.astype(np.uint8)

    def _update_one(self, pred: dict, target: dict) -> None:
        image_id = len(self.images) + 1
        g_labels = _np(target["labels"]).astype(np.int64)
        keep = np.isin(g_labels, list(CLASSES))
        g_labels = g_labels[keep]
        g_boxes = xyxy_to_xywh(_np(target["boxes"]))[keep]
        g_masks_all = _np(target["masks"]).astype(np.uint8)
        hw = tuple(g_masks_all.shape[-2:])
        g_masks = g_masks_all[keep]
        self.images.append(
            {
                "id": image_id,
                "height": int(hw[0]),
                "width": int(hw[1]),
                "source_image_id": int(_np(target.get("image_id", -1))),
            }
        )
        g_rles = encode_masks(g_masks)
        g_areas = g_masks.reshape(len(g_masks), -1).sum(1) if len(g_masks) else np.zeros(0)
        for box, lab, rle, area in zip(g_boxes, g_labels, g_rles, g_areas, strict=True):
            self.gt.append(
                {
                    "id": len(self.gt) + 1,
                    "image_id": image_id,
                    "category_id": int(lab),
                    "bbox": box.tolist(),
                    "area": float(area),
                    "iscrowd": 0,
                    "segmentation": rle,
                }
            )
        uncommon = g_labels == CATEGORY_CAR_UNCOMMON

        p_labels = _np(pred["labels"]).astype(np.int64)
        p_keep = np.isin(p_labels, list(CLASSES))
        p_labels = p_labels[p_keep]
        p_scores = _np(pred["scores"]).astype(np.float64)[p_keep]
        p_boxes = xyxy_to_xywh(_np(pred["boxes"]))[p_keep]
        n = len(p_labels)
        p_masks = self._masks(pred["masks"], hw)[p_keep] if "masks" in pred else None
        p_rles = encode_masks(p_masks) if p_masks is not None else []
        for i in range(n):
            base = {"image_id": image_id, "category_id": int(p_labels[i]), "score": float(p_scores[i])}
            self.dt_bbox.append({**base, "bbox": p_boxes[i].tolist()})
            if p_masks is not None:
                self.dt_segm.append({**base, "segmentation": p_rles[i]})

        # Dynamic-part segmentation: a separate one-category COCO evaluation.
        if "part_masks" in target:
            self.has_parts = True
            g_parts = _np(target["part_masks"]).astype(np.uint8)[keep]
            for j in np.where(uncommon)[0]:
                area = int(g_parts[j].sum())
                if area == 0:
                    continue
                rle = encode_masks(g_parts[j][None])[0]
                self.gt_part.append(
                    {
                        "id": len(self.gt_part) + 1,
                        "image_id": image_id,
                        "category_id": 1,
                        "bbox": mask_utils.toBbox(rle).tolist(),
                        "area": float(area),
                        "iscrowd": 0,
                        "segmentation": rle,
                    }
                )
        if "part_masks" in pred:
            p_parts = self._masks(pred["part_masks"], hw)[p_keep]
            for i in np.where(p_labels == CATEGORY_CAR_UNCOMMON)[0]:
                self.dt_part.append(
                    {
                        "image_id": image_id,
                        "category_id": 1,
                        "score": float(p_scores[i]),
                        "segmentation": encode_masks(p_parts[i][None])[0],
                    }
                )

        self._update_gt_boxes(pred, target, keep, uncommon, g_masks, hw)

        # Max IoU and state matching over confident, class-agnostic predictions.
        conf = p_scores >= self.score_thresh
        crowd = [0] * len(g_boxes)
        box_iou = (
            mask_utils.iou(p_boxes[conf], g_boxes, crowd)
            if conf.any() and len(g_boxes)
            else np.zeros((int(conf.sum()), len(g_boxes)))
        )
        box_iou = np.asarray(box_iou, dtype=np.float64).reshape(int(conf.sum()), len(g_boxes))
        best_box = box_iou.max(0) if len(box_iou) else np.zeros(len(g_boxes))
        self.max_iou["bbox"] += best_box[uncommon].tolist()
        self.max_iou["bbox_all"] += best_box.tolist()
        if p_masks is not None:
            conf_rles = [r for r, c in zip(p_rles, conf, strict=True) if c]
            seg_iou = (
                np.asarray(mask_utils.iou(conf_rles, g_rles, crowd), dtype=np.float64).reshape(len(conf_rles), -1)
                if conf_rles and g_rles
                else np.zeros((len(conf_rles), len(g_boxes)))
            )
            best_seg = seg_iou.max(0) if len(seg_iou) else np.zeros(len(g_boxes))
            self.max_iou["segm"] += best_seg[uncommon].tolist()
            self.max_iou["segm_all"] += best_seg.tolist()

        if "states" in pred and "states" in target:
            self.has_states = True
            s = len(self.state_items)
            g_states = _np(target["states"]).astype(np.float64).reshape(len(keep), s)[keep] >= 0.5
            p_states = _np(pred["states"]).astype(np.float64).reshape(len(p_keep), s)[p_keep][conf] >= self.state_thresh
            match = greedy_match(box_iou, p_scores[conf], self.match_iou)
            for key, sel in (("uncommon", uncommon), ("all", np.ones_like(uncommon))):
                self.state_total[key] += int(sel.sum())
                m = sel & (match >= 0)
                self.state_matched[key] += int(m.sum())
                if m.any():
                    self.state_counts[key] += (p_states[match[m]] == g_states[m]).sum(0)
                    if key == "uncommon":
                        p, g = p_states[match[m]], g_states[m]
                        self.state_confusion["tp"] += (p & g).sum(0)
                        self.state_confusion["fp"] += (p & ~g).sum(0)
                        self.state_confusion["fn"] += (~p & g).sum(0)

    def _update_gt_boxes(self, pred: dict, target: dict, keep, uncommon, g_masks, hw) -> None:
        """Accumulate the ``gtbox_*`` figures of one image (see the module docstring)."""
        for key in ("gt_box_part_masks", "gt_box_states", "gt_box_uncommon"):
            if key in pred and len(pred[key]) != len(keep):
                raise ValueError(f"prediction {key!r}: {len(pred[key])} rows for {len(keep)} target instances")
        if "gt_box_uncommon" in pred and keep.any():
            self.gtbox["uncommon_p"].append(_np(pred["gt_box_uncommon"]).astype(np.float64).reshape(-1)[keep])
            self.gtbox["uncommon_g"].append(np.asarray(uncommon, bool))
        rows = np.where(uncommon)[0]
        if "gt_box_part_masks" in pred and "part_masks" in target:
            p_parts = self._masks(pred["gt_box_part_masks"], hw)[keep].astype(bool)
            g_parts = _np(target["part_masks"]).astype(bool)[keep]
            for j in rows:
                if g_parts[j].any():
                    self.gtbox["part_iou"].append(_mask_iou(p_parts[j], g_parts[j]))
                    self.gtbox["part_iou_car"].append(_mask_iou(g_masks[j].astype(bool), g_parts[j]))
        if "gt_box_states" in pred and "states" in target and len(rows):
            shape = (len(keep), len(self.state_items))
            p_states = _np(pred["gt_box_states"]).astype(np.float64).reshape(shape)[keep][rows]
            g_states = _np(target["states"]).astype(np.float64).reshape(shape)[keep][rows] >= 0.5
            self.gtbox["states_p"].append(p_states)
            self.gtbox["states_g"].append(g_states)

    def _gt_box_scores(self) -> dict[str, float]:
        out: dict[str, float] = {}
        if self.gtbox["part_iou"]:
            iou = np.asarray(self.gtbox["part_iou"])
            out["gtbox_part_iou"] = float(iou.mean())
            out["gtbox_part_iou_whole_car"] = float(np.mean(self.gtbox["part_iou_car"]))
            out["gtbox_part_hit50"] = float((iou >= 0.5).mean())
        if self.gtbox["states_p"]:
            p, g = np.concatenate(self.gtbox["states_p"]), np.concatenate(self.gtbox["states_g"])
            aucs = np.array([roc_auc(p[:, k], g[:, k]) for k in range(p.shape[1])])
            out.update({f"gtbox_state_auc_{n}": float(a) for n, a in zip(self.state_items, aucs, strict=True)})
            out["gtbox_state_auc"] = _nan_mean(aucs)
            set_ = p >= self.state_thresh
            tp, fp, fn = (set_ & g).sum(0), (set_ & ~g).sum(0), (~set_ & g).sum(0)
            out["gtbox_state_f1"] = _nan_mean(_ratio(2 * tp, 2 * tp + fp + fn))
        if self.gtbox["uncommon_p"]:
            out["gtbox_uncommon_auc"] = roc_auc(
                np.concatenate(self.gtbox["uncommon_p"]), np.concatenate(self.gtbox["uncommon_g"])
            )
        return out

    # --------------------------------------------------------------------------------------- compute
    def compute(self) -> dict[str, float]:
        """Flat metric dict (see the module docstring); NaN where a metric has no ground truth."""
        out: dict[str, float] = {}
        cats = [{"id": c, "name": n, "supercategory": "vehicle"} for c, n in CLASSES.items()]
        gt = {"images": self.images, "annotations": self.gt, "categories": cats}
        for iou_type, dets in (("bbox", self.dt_bbox), ("segm", self.dt_segm)):
            for k, v in coco_evaluate(gt, dets, iou_type, self.backend).items():
                out[f"{iou_type}_{k}"] = v
        if self.has_parts:
            gt_part = {"images": self.images, "annotations": self.gt_part, "categories": [PART_CATEGORY]}
            part = coco_evaluate(gt_part, self.dt_part, "segm", self.backend)
            out.update({f"part_{k}": v for k, v in part.items() if not k.startswith("map_dynamic")})
        for key, vals in self.max_iou.items():
            kind, _, scope = key.partition("_")
            out[f"{kind}_max_iou{'_' + scope if scope else ''}"] = float(np.mean(vals)) if vals else float("nan")
        if self.has_states:
            for key, suffix in (("uncommon", ""), ("all", "_all")):
                m = self.state_matched[key]
                rate = self.state_counts[key] / m if m else np.full(len(self.state_items), np.nan)
                out[f"state_match{suffix}"] = float(np.mean(rate)) if m else float("nan")
                if key == "uncommon":
                    out.update(
                        {f"state_match_{name}": float(r) for name, r in zip(self.state_items, rate, strict=True)}
                    )
                total = self.state_total[key]
                out[f"state_recall{suffix}"] = m / total if total else float("nan")
            out.update(self._state_item_scores())
        out.update(self._gt_box_scores())
        return out

    def _state_item_scores(self) -> dict[str, float]:
        """All-closed floor, per-item precision / recall / F1 of the set value and their macro F1."""
        tp, fp, fn = (self.state_confusion[k].astype(np.float64) for k in ("tp", "fp", "fn"))
        m = self.state_matched["uncommon"]
        # The all-closed predictor is right on an item exactly where GT is 0: m - (TP + FN) of m.
        closed = 1.0 - (tp + fn) / m if m else np.full(len(self.state_items), np.nan)
        out = {"state_match_all_closed": float(np.mean(closed)) if m else float("nan")}

        precision, recall, f1 = _ratio(tp, tp + fp), _ratio(tp, tp + fn), _ratio(2 * tp, 2 * tp + fp + fn)
        for name, p, r, f in zip(self.state_items, precision, recall, f1, strict=True):
            out[f"state_precision_{name}"] = float(p)
            out[f"state_recall_{name}"] = float(r)
            out[f"state_f1_{name}"] = float(f)
        out["state_f1"] = _nan_mean(f1)
        return out
