"""Pure building blocks of the VHI network: pairs, their labels, the spatial interaction pattern, the pose
vector.

Boxes are (N, 4) float ``x0, y0, x1, y1`` pixels (pixel edges) of one image; a *pair* is a (person, vehicle)
index pair of that image. Interaction labels index ``augment.vocab.INTERACTION_LABELS``, parts index
``augment.vocab.MOVABLE_PARTS``. Ground-truth interactions ride in a detection target as
``target["interactions"]`` (M, 4) int64 rows ``[person index, vehicle index, label index, part index]``
into the target's instances (``datamodules.sample.to_tensors``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from augment.vocab import INTERACTION_LABELS

#: Side of the spatial interaction pattern (HO-RCNN: 64 x 64).
PATTERN_SIZE = 64
#: COCO-17 keypoints: the pose vector has 2 x 17 = 34 entries.
NUM_KEYPOINTS = 17
#: Negatives kept per positive pair in training (iCAN/TIN keep up to 60 detector negatives per image; with
#: 15 x 15 candidate pairs and 1-2 positives per image, 3 per positive keeps the classes near 1:3).
NEG_PER_POS = 3


def pattern_frame(person_boxes: Tensor, vehicle_boxes: Tensor, size: int = PATTERN_SIZE) -> tuple[Tensor, Tensor]:
    """Image coordinates of the pattern's pixel centres, per pair (HO-RCNN's interaction pattern window).

    The window is the union of the two boxes; its longer side is scaled to ``size`` pixels and the shorter
    side padded equally on both sides, so the union is centred. Returns ``xs`` (P, size) and ``ys``
    (P, size): the image x of every pattern column centre and the image y of every row centre.
    """
    x0 = torch.minimum(person_boxes[:, 0], vehicle_boxes[:, 0])
    y0 = torch.minimum(person_boxes[:, 1], vehicle_boxes[:, 1])
    x1 = torch.maximum(person_boxes[:, 2], vehicle_boxes[:, 2])
    y1 = torch.maximum(person_boxes[:, 3], vehicle_boxes[:, 3])
    w = (x1 - x0).clamp(min=1e-6)
    h = (y1 - y0).clamp(min=1e-6)
    scale = size / torch.maximum(w, h)  # pattern pixels per image pixel
    off_x = (size - w * scale) / 2
    off_y = (size - h * scale) / 2
    centres = torch.arange(size, dtype=person_boxes.dtype, device=person_boxes.device) + 0.5
    xs = x0[:, None] + (centres[None] - off_x[:, None]) / scale[:, None]
    ys = y0[:, None] + (centres[None] - off_y[:, None]) / scale[:, None]
    return xs, ys


def _box_channel(boxes: Tensor, xs: Tensor, ys: Tensor) -> Tensor:
    inside_x = (xs >= boxes[:, 0:1]) & (xs < boxes[:, 2:3])
    inside_y = (ys >= boxes[:, 1:2]) & (ys < boxes[:, 3:4])
    return (inside_y[:, :, None] & inside_x[:, None, :]).to(xs.dtype)


def interaction_pattern(
    person_boxes: Tensor,
    vehicle_boxes: Tensor,
    part_masks: Tensor | None = None,
    size: int = PATTERN_SIZE,
    part_thresh: float = 0.5,
) -> Tensor:
    """The spatial stream's input: (P, 2 or 3, size, size) binary float maps of each pair.

    Channel 0: the person box, 1: the vehicle box (HO-RCNN's two-channel pattern; a pattern pixel is 1 when
    its centre lies inside the box). Channel 2 (the paper's addition, only when ``part_masks`` is given):
    the vehicle's dynamic-part mask, warped by the same transform. ``part_masks`` (P, M, M) probabilities
    in the vehicle box's frame (the mask head's RoI output: the M x M grid spans the box); it is sampled
    bilinearly at the pattern's pixel centres and thresholded at ``part_thresh``; zero outside the box.
    """
    xs, ys = pattern_frame(person_boxes, vehicle_boxes, size)
    channels = [_box_channel(person_boxes, xs, ys), _box_channel(vehicle_boxes, xs, ys)]
    if part_masks is not None:
        vw = (vehicle_boxes[:, 2] - vehicle_boxes[:, 0]).clamp(min=1e-6)
        vh = (vehicle_boxes[:, 3] - vehicle_boxes[:, 1]).clamp(min=1e-6)
        # grid_sample's (align_corners=False) -1 / +1 are the outer edges of the mask grid = the box edges.
        gx = 2 * (xs - vehicle_boxes[:, 0:1]) / vw[:, None] - 1
        gy = 2 * (ys - vehicle_boxes[:, 1:2]) / vh[:, None] - 1
        n = len(gx)
        grid = torch.stack([gx[:, None, :].expand(n, size, size), gy[:, :, None].expand(n, size, size)], dim=-1)
        part = F.grid_sample(
            part_masks[:, None].to(xs.dtype), grid, mode="bilinear", padding_mode="zeros", align_corners=False
        )[:, 0]
        channels.append((part >= part_thresh).to(xs.dtype) * channels[1])
    return torch.stack(channels, dim=1)


def pose_vector(keypoints: Tensor, boxes: Tensor) -> Tensor:
    """The pose stream's input: (P, 34) keypoint coordinates relative to the person box, in [0, 1].

    ``keypoints`` (P, 17, 3) COCO ``x, y, v`` pixels; ``boxes`` (P, 4) the person boxes. Entry ``2k`` is
    ``(x_k - x0) / w``, ``2k + 1`` is ``(y_k - y0) / h``, clamped to [0, 1] (No-Frills' box-relative
    encoding); both are 0 for a keypoint that is not labelled or not seen (``v = 0``).
    """
    w = (boxes[:, 2] - boxes[:, 0]).clamp(min=1e-6)
    h = (boxes[:, 3] - boxes[:, 1]).clamp(min=1e-6)
    rel_x = ((keypoints[..., 0] - boxes[:, 0:1]) / w[:, None]).clamp(0, 1)
    rel_y = ((keypoints[..., 1] - boxes[:, 1:2]) / h[:, None]).clamp(0, 1)
    seen = (keypoints[..., 2] > 0).to(rel_x.dtype)
    return torch.stack([rel_x * seen, rel_y * seen], dim=-1).flatten(1)


def build_pairs(
    person_scores: Tensor, vehicle_scores: Tensor, max_people: int = 15, max_vehicles: int = 15
) -> tuple[Tensor, Tensor]:
    """Every kept person with every kept vehicle of an image (UPT/SCG), at most ``max_people`` people and
    ``max_vehicles`` vehicles, the highest-scoring ones (ties: lower index first).

    Returns (person index (P,), vehicle index (P,)) int64, person-major: ``P = min(Np, 15) * min(Nv, 15)``.
    """
    dev = person_scores.device
    keep_p = torch.sort(torch.argsort(-person_scores, stable=True)[:max_people]).values
    keep_v = torch.sort(torch.argsort(-vehicle_scores.to(dev), stable=True)[:max_vehicles]).values
    pi = keep_p[:, None].expand(len(keep_p), len(keep_v)).reshape(-1)
    vi = keep_v[None, :].expand(len(keep_p), len(keep_v)).reshape(-1)
    return pi, vi


def box_iou(a: Tensor, b: Tensor) -> Tensor:
    """(N, 4) x (M, 4) -> (N, M) IoU of the continuous rectangles (the metric's definition)."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(union))


def gt_pairs(target: dict) -> dict[str, Tensor]:
    """The GT pairs of a target (``VHIEvaluator``'s GT format): ``person_boxes``, ``vehicle_boxes`` (G, 4),
    ``labels``, ``parts`` (G,) from ``target["interactions"]`` and ``target["boxes"]``."""
    boxes = target["boxes"]
    inter = target.get("interactions")
    if inter is None:
        inter = torch.zeros(0, 4, dtype=torch.int64, device=boxes.device)
    inter = inter.reshape(-1, 4).long()
    return {
        "person_boxes": boxes[inter[:, 0]].reshape(-1, 4),
        "vehicle_boxes": boxes[inter[:, 1]].reshape(-1, 4),
        "labels": inter[:, 2],
        "parts": inter[:, 3],
    }


def pair_targets(
    person_boxes: Tensor,
    vehicle_boxes: Tensor,
    gt: dict[str, Tensor],
    num_labels: int = len(INTERACTION_LABELS),
    iou_thresh: float = 0.5,
) -> tuple[Tensor, Tensor]:
    """Training labels of pairs from the GT interaction records (:func:`gt_pairs`).

    A pair is positive for label c when a GT pair of label c overlaps it with min(IoU_person, IoU_vehicle)
    >= ``iou_thresh`` (the metric's rule). Returns ``labels`` (P, C) float multi-hot (all zero: a negative,
    non-interacting pair) and ``parts`` (P,) int64, the part of the best-overlapping positive GT pair
    (-1 for negatives).
    """
    p = len(person_boxes)
    labels = torch.zeros(p, num_labels, dtype=torch.float32, device=person_boxes.device)
    parts = torch.full((p,), -1, dtype=torch.int64, device=person_boxes.device)
    if p == 0 or len(gt["labels"]) == 0:
        return labels, parts
    overlap = torch.minimum(box_iou(person_boxes, gt["person_boxes"]), box_iou(vehicle_boxes, gt["vehicle_boxes"]))
    positive = overlap >= iou_thresh  # (P, G)
    hits = positive.nonzero()
    labels[hits[:, 0], gt["labels"][hits[:, 1]]] = 1.0
    best = torch.where(positive, overlap, torch.full_like(overlap, -1.0)).argmax(1)
    has = positive.any(1)
    parts[has] = gt["parts"][best[has]]
    return labels, parts


def sample_pairs(labels: Tensor, neg_per_pos: int = NEG_PER_POS, generator: torch.Generator | None = None) -> Tensor:
    """Indices of the pairs a training step uses: every positive pair and at most ``neg_per_pos`` negatives
    per positive (``neg_per_pos`` negatives when the image has no positive), drawn uniformly without
    replacement. ``labels`` (P, C) multi-hot; returns (K,) int64 sorted."""
    positive = labels.any(1)
    pos = positive.nonzero().flatten()
    neg = (~positive).nonzero().flatten()
    n_neg = min(len(neg), neg_per_pos * max(len(pos), 1))
    if n_neg < len(neg):
        order = torch.randperm(len(neg), generator=generator)[:n_neg].to(neg.device)
        neg = neg[order]
    return torch.sort(torch.cat([pos, neg])).values
