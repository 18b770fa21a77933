"""Task heads and losses added to Mask R-CNN: state vector (12 items) and dynamic-part mask.

Shapes: P = number of RoIs, M = mask resolution (28), C = channels of the fused FPN (256 or 512).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.detection.faster_rcnn import TwoMLPHead
from torchvision.models.detection.roi_heads import project_masks_on_boxes

#: Where the state vector is regressed from.
STATE_HEADS = ("mask_branch", "box_branch", "none")


class MaskBranchStateHead(nn.Module):
    """State vector from the mask branch (the paper, Sec. "State Description").

    The paper regresses the part state vector "through the sequential convolution layers and a fully
    connected layer in the mask branch": the input is the output of the mask head's four 3x3 convs,
    (P, 256, 14, 14); a 2x2 average pool (to 7x7, which keeps the FC at 12.5k inputs per output) and one
    FC give (P, num_states) logits.
    """

    def __init__(self, in_channels: int = 256, resolution: int = 14, num_states: int = 12):
        super().__init__()
        self.pool = nn.AvgPool2d(2)
        self.fc = nn.Linear(in_channels * (resolution // 2) ** 2, num_states)

    def forward(self, mask_features: Tensor) -> Tensor:
        return self.fc(self.pool(mask_features).flatten(1))


class BoxBranchStateHead(nn.Module):
    """State vector from its own RoIAlign 7x7 + 2-FC (1024) head (the authors' released code).

    Input: pooled RoI features (P, C, 7, 7); output (P, num_states) logits.
    """

    def __init__(self, in_channels: int, resolution: int = 7, representation_size: int = 1024, num_states: int = 12):
        super().__init__()
        self.mlp = TwoMLPHead(in_channels * resolution**2, representation_size)
        self.fc = nn.Linear(representation_size, num_states)

    def forward(self, roi_features: Tensor) -> Tensor:
        return self.fc(self.mlp(roi_features))


def gather_per_roi(values: list[Tensor], matched_idxs: list[Tensor]) -> Tensor:
    """Per-RoI copies of per-instance ground truth: ``cat_i values[i][matched_idxs[i]]``.

    This is how every extra ground-truth field follows its proposal: a RoI matched to GT instance j of
    image i gets ``values[i][j]`` (states, labels, ...). Shapes: values[i] (N_i, ...), matched_idxs[i]
    (P_i,) int64 -> (sum P_i, ...).
    """
    return torch.cat([v[idx] for v, idx in zip(values, matched_idxs, strict=True)], dim=0)


def part_mask_loss(
    part_logits: Tensor,
    proposals: list[Tensor],
    gt_part_masks: list[Tensor],
    gt_labels: list[Tensor],
    matched_idxs: list[Tensor],
    uncommon_label: int,
    pos_weight: float,
) -> Tensor:
    """L_part: per-pixel sigmoid cross-entropy of the class-agnostic part channel (the paper, Sec.
    "Dynamic Part Segmentation"), on positive RoIs matched to an uncommon-state car only.

    Args:
        part_logits: (P, M, M) logits of the extra (K+1-th) mask channel for the positive RoIs.
        proposals: per image (P_i, 4) positive RoI boxes, resized-image pixels, xyxy.
        gt_part_masks: per image (N_i, H, W) uint8 ground-truth part masks (resized image).
        gt_labels: per image (N_i,) int64 GT labels; matched_idxs: per image (P_i,) GT index of each RoI.
        pos_weight: weight of positive pixels in the BCE (the authors' code uses 10; 1 = plain average).

    Returns:
        scalar; ``0 * part_logits.sum()`` (keeps the graph) when no RoI matches an uncommon car.
    """
    m = part_logits.shape[-1]
    targets, keep_all = [], []
    for props, parts, labels, idx in zip(proposals, gt_part_masks, gt_labels, matched_idxs, strict=True):
        keep = labels[idx] == uncommon_label
        keep_all.append(keep)
        if keep.any():
            targets.append(project_masks_on_boxes(parts, props[keep], idx[keep], m))
    keep = torch.cat(keep_all)
    if not targets:
        return part_logits.sum() * 0
    target = torch.cat(targets, dim=0)
    weight = torch.as_tensor(pos_weight, dtype=part_logits.dtype, device=part_logits.device)
    return F.binary_cross_entropy_with_logits(part_logits[keep], target, pos_weight=weight)


def state_loss(state_logits: Tensor, gt_states: Tensor, mask: Tensor | None = None, pos_weight: float = 1.0) -> Tensor:
    """L_state: mean sigmoid cross-entropy over RoIs and the 12 state items (the paper).

    state_logits (P, S), gt_states (P, S) float in {0, 1}; ``mask`` (P,) bool selects the RoIs that count.
    ``pos_weight``: weight of the set ("on"/"open") items in the cross-entropy, ``-w y log p - (1 - y)
    log(1 - p)`` per item (1: the paper's plain mean). Most items of most cars are closed, so the plain
    mean is low for the all-closed output; a weight near (closed items) / (set items) balances the two.
    """
    if pos_weight <= 0:
        raise ValueError(f"model.state_pos_weight: expected > 0, got {pos_weight}")
    if mask is not None:
        state_logits, gt_states = state_logits[mask], gt_states[mask]
    if state_logits.numel() == 0:
        return state_logits.sum() * 0
    weight = None
    if pos_weight != 1.0:
        weight = torch.as_tensor(pos_weight, dtype=state_logits.dtype, device=state_logits.device)
    return F.binary_cross_entropy_with_logits(state_logits, gt_states.to(state_logits.dtype), pos_weight=weight)


def balanced_subset(gt_idx: Tensor, limit: int) -> Tensor:
    """At most ``limit`` of the RoIs matched to ``gt_idx`` (P,) GT instances, the instances taking turns.

    Every instance's RoIs are shuffled (torch's global generator: seeded runs repeat); the subset takes the
    first RoI of each instance, then the second of each, and so on, so up to ``limit`` instances all keep
    one. ``limit <= 0`` or ``P <= limit``: every RoI. Returns (min(P, limit),) int64 indices into
    ``gt_idx``.
    """
    n = len(gt_idx)
    if limit <= 0 or n <= limit:
        return torch.arange(n, device=gt_idx.device)
    perm = torch.randperm(n).to(gt_idx.device)
    groups = gt_idx[perm]
    order = torch.argsort(groups, stable=True)
    sorted_groups = groups[order]
    start = torch.ones(n, dtype=torch.bool, device=gt_idx.device)
    start[1:] = sorted_groups[1:] != sorted_groups[:-1]
    position = torch.arange(n, device=gt_idx.device)
    group_start = torch.cummax(torch.where(start, position, 0), dim=0).values
    turn = torch.empty_like(position)
    turn[order] = position - group_start  # each RoI's place among its instance's shuffled RoIs
    return perm[torch.argsort(turn, stable=True)[:limit]]


#: Largest side jitter of :func:`jittered_copies` (fraction of the box's width / height): every copy then
#: overlaps its box with IoU >= 0.64 (all four sides moved inwards), above the RoI heads' 0.5 threshold.
MAX_ROI_JITTER = 0.1


def jittered_copies(boxes: Tensor, copies: int, jitter: float, image_shape: tuple[int, int]) -> Tensor:
    """Each box followed by ``copies - 1`` jittered copies, as extra positive RoIs of that box.

    Each side of a copy moves by ``U(-jitter, jitter)`` times the box's width (x sides) or height (y sides),
    drawn from torch's global generator (seeded runs repeat), then the copy is clipped to the image.

    Args:
        boxes: (N, 4) xyxy pixels of the resized image.
        copies: RoIs per box (>= 1; the first is the box itself).
        jitter: in [0, ``MAX_ROI_JITTER``].
        image_shape: (H, W) of the resized image.

    Returns:
        (N * copies, 4), box i's RoIs at rows ``i * copies .. (i + 1) * copies - 1``.
    """
    if copies < 1:
        raise ValueError(f"model.uncommon_rois: expected >= 1 RoIs per car, got {copies}")
    if not 0.0 <= jitter <= MAX_ROI_JITTER:
        raise ValueError(f"model.roi_jitter: expected a fraction in [0, {MAX_ROI_JITTER}], got {jitter}")
    out = boxes.repeat_interleave(copies, dim=0)
    if len(out) == 0 or copies == 1:
        return out
    wh = (boxes[:, 2:] - boxes[:, :2]).repeat(1, 2).repeat_interleave(copies, dim=0)
    noise = (torch.rand(out.shape, dtype=out.dtype).to(out.device) * 2 - 1) * jitter
    noise[::copies] = 0  # the first RoI of each box is the box itself
    out = out + noise * wh
    h, w = image_shape
    out[:, 0::2] = out[:, 0::2].clamp(0, w)
    out[:, 1::2] = out[:, 1::2].clamp(0, h)
    return out
