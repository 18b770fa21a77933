"""COCO evaluation with a choice of backend: ``pycocotools`` or ``faster_coco_eval`` (same numbers).

Inputs are in-memory COCO structures: a ground-truth dataset dict (``images``, ``annotations``,
``categories``; segmentations as RLE with ``str`` counts) and a list of detection dicts
(``image_id``, ``category_id``, ``score``, ``bbox`` xywh or ``segmentation`` RLE).
"""

from __future__ import annotations

import contextlib
import io

import numpy as np

BACKENDS = ("pycocotools", "faster_coco_eval")

#: Names of COCOeval's 12 summary numbers (``stats``), as flat-key suffixes.
STAT_NAMES = (
    "map",
    "map_50",
    "map_75",
    "map_small",
    "map_medium",
    "map_large",
    "mar_1",
    "mar_10",
    "mar_100",
    "mar_small",
    "mar_medium",
    "mar_large",
)


def _classes(backend: str):
    if backend == "pycocotools":
        from pycocotools.coco import COCO
        from pycocotools.cocoeval import COCOeval

        return COCO, COCOeval
    if backend == "faster_coco_eval":
        try:
            from faster_coco_eval import COCO, COCOeval_faster
        except ImportError as e:  # optional dependency ('test' extra)
            raise ImportError("metrics backend faster_coco_eval needs `pip install faster-coco-eval`") from e
        return COCO, COCOeval_faster
    raise ValueError(f"metrics.backend: expected one of {BACKENDS}, got {backend!r}")


def coco_evaluate(gt: dict, dets: list[dict], iou_type: str, backend: str = "pycocotools") -> dict[str, float]:
    """COCO mAP of ``dets`` against ``gt`` for ``iou_type`` in {``bbox``, ``segm``}.

    Returns the 12 summary numbers under :data:`STAT_NAMES` plus ``map_<category name>`` (AP@[.5:.95],
    area all, 100 detections) per category. Values COCOeval reports as -1 (no ground truth) become NaN;
    with ground truth but no detections every AP is 0.
    """
    coco_cls, eval_cls = _classes(backend)
    cat_names = {c["id"]: c["name"] for c in gt["categories"]}
    has_gt = {c: any(a["category_id"] == c for a in gt["annotations"]) for c in cat_names}
    if not gt["annotations"] or not dets:
        val = 0.0 if gt["annotations"] else float("nan")
        out = {k: val for k in STAT_NAMES}
        out.update({f"map_{n}": (0.0 if has_gt[c] else float("nan")) for c, n in cat_names.items()})
        return out
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = coco_cls()
        coco_gt.dataset = {k: list(v) for k, v in gt.items()}
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes([dict(d) for d in dets])
        ev = eval_cls(coco_gt, coco_dt, iou_type)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    stats = np.asarray(ev.stats, dtype=np.float64)
    out = {k: (float(v) if v > -1 else float("nan")) for k, v in zip(STAT_NAMES, stats, strict=True)}
    # precision: (T iou thresholds, R recall points, K categories, A area ranges, M max-dets)
    precision = np.asarray(ev.eval["precision"])
    cat_ids = list(ev.params.catIds)
    for c, name in cat_names.items():
        p = precision[:, :, cat_ids.index(c), 0, -1]
        p = p[p > -1]
        out[f"map_{name}"] = float(p.mean()) if p.size else float("nan")
    return out
