"""Task heads and losses added to Mask R-CNN: state vector (12 items) and dynamic-part mask.

Shapes: P = number of RoIs, M = mask resolution (28), C = channels of the fused FPN (256 or 512).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.detection.faster_rcnn import TwoMLPHead
from torchvision.models.detection.roi_heads import project_masks_on_boxes
from torchvision.ops import roi_align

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
    extra: tuple[Tensor, Tensor] | None = None,
    prepared: tuple[Tensor, Tensor | None] | None = None,
) -> Tensor:
    """L_part: per-pixel sigmoid cross-entropy of the class-agnostic part channel (the paper, Sec.
    "Dynamic Part Segmentation"), on positive RoIs matched to an uncommon-state car only.

    Args:
        part_logits: (P, M, M) logits of the extra (K+1-th) mask channel for the positive RoIs.
        proposals: per image (P_i, 4) positive RoI boxes, resized-image pixels, xyxy.
        gt_part_masks: per image (N_i, H, W) uint8 ground-truth part masks (resized image).
        gt_labels: per image (N_i,) int64 GT labels; matched_idxs: per image (P_i,) GT index of each RoI.
        pos_weight: weight of positive pixels in the BCE (the authors' code uses 10; 1 = plain average).
        extra: (n, M, M) logits and targets of more uncommon cars' RoIs that join the mean (the crop
            head's recalled crops, :class:`CropMemory`).
        prepared: what :func:`part_targets` returns for these arguments, when the caller already has it.

    Returns:
        scalar; ``0 * part_logits.sum()`` (keeps the graph) when no RoI matches an uncommon car.
    """
    m = part_logits.shape[-1]
    keep, target = prepared or part_targets(proposals, gt_part_masks, gt_labels, matched_idxs, uncommon_label, m)
    logits = part_logits[keep]
    if extra is not None:
        logits = torch.cat([logits, extra[0].to(logits.dtype)])
        target = extra[1].to(logits.dtype) if target is None else torch.cat([target, extra[1].to(target.dtype)])
    if target is None or len(logits) == 0:
        return part_logits.sum() * 0
    weight = torch.as_tensor(pos_weight, dtype=logits.dtype, device=logits.device)
    return F.binary_cross_entropy_with_logits(logits, target.to(logits.dtype), pos_weight=weight)


def part_targets(
    proposals: list[Tensor],
    gt_part_masks: list[Tensor],
    gt_labels: list[Tensor],
    matched_idxs: list[Tensor],
    uncommon_label: int,
    resolution: int,
) -> tuple[Tensor, Tensor | None]:
    """L_part's targets: which RoIs count (P,) bool (matched to an uncommon car) and their GT part masks
    projected on the RoIs, (n, resolution, resolution) float in [0, 1] (None when no RoI counts)."""
    targets, keep_all = [], []
    for props, parts, labels, idx in zip(proposals, gt_part_masks, gt_labels, matched_idxs, strict=True):
        keep = labels[idx] == uncommon_label
        keep_all.append(keep)
        if keep.any():
            targets.append(project_masks_on_boxes(parts, props[keep], idx[keep], resolution))
    return torch.cat(keep_all), (torch.cat(targets, dim=0) if targets else None)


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


def _conv_block(cin: int, cout: int) -> nn.Sequential:
    """Two 3x3 conv + GroupNorm + ReLU layers. GroupNorm, not BatchNorm: a training step's crops are a few
    cars of two images, many of them jittered copies of one car, so batch statistics would describe those
    cars rather than cars in general (and differ from what inference normalises with)."""
    layers: list[nn.Module] = []
    for i, o in ((cin, cout), (cout, cout)):
        norm = nn.GroupNorm(math.gcd(8, o), o)
        layers += [nn.Conv2d(i, o, 3, padding=1, bias=False), norm, nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class CropPartStateHead(nn.Module):
    """Dynamic-part mask and state vector from the car's own pixels (``model.crop_head``).

    Instead of the FPN features pooled into the mask branch, a small U-shaped CNN reads each RoI's crop of
    the network's input image: the box grown by ``context`` of its width / height on every side, resampled
    to ``crop_size`` pixels (RoIAlign), whatever the car's size in the image. A car then reaches the head
    at one scale, centred, its own pixels only; a car of 30 pixels, which the FPN gives a few feature
    cells, fills the crop. Encoder: four stages of two 3x3 convs (``width`` x 1, 2, 4, 8 channels), 2x2
    max-pool between them; decoder: two upsampling stages with skip connections back to ``crop_size / 2``,
    a 1x1 conv to the part logits, resampled to the box's own ``resolution`` frame (the frame of
    torchvision's mask targets and of ``paste_masks_in_image``). The state logits come from a 2-layer MLP
    (64 hidden units) on the encoder's global average pool and, with the part output, the decoder's
    features averaged under the predicted part mask: where the part is says which item it is.

    ``head(head.crops(images, boxes))``: images (B, 3, H, W), the normalised batch the backbone reads;
    boxes per image (P_i, 4) xyxy in its pixels. Returns part logits (P, resolution, resolution) (None
    without ``part``) and state logits (P, num_states) (None without ``num_states``).
    """

    def __init__(
        self,
        width: int = 16,
        crop_size: int = 64,
        context: float = 0.1,
        resolution: int = 28,
        num_states: int = 12,
        part: bool = True,
    ):
        super().__init__()
        if crop_size % 8 or crop_size < 16:
            raise ValueError(f"model.crop_size: expected a multiple of 8 of at least 16, got {crop_size}")
        if not 0.0 <= context <= 0.5:
            raise ValueError(f"model.crop_context: expected a fraction in [0, 0.5], got {context}")
        if width < 1:
            raise ValueError(f"model.crop_width: expected >= 1 channels, got {width}")
        self.crop_size, self.context, self.resolution = int(crop_size), float(context), int(resolution)
        w = int(width)
        self.enc = nn.ModuleList([_conv_block(3, w), _conv_block(w, 2 * w), _conv_block(2 * w, 4 * w)])
        self.bottom = _conv_block(4 * w, 8 * w)
        self.part = None
        if part:
            self.up3 = _conv_block(8 * w + 4 * w, 4 * w)
            self.up2 = _conv_block(4 * w + 2 * w, 2 * w)
            self.part = nn.Conv2d(2 * w, 1, 1)
        self.state = None
        if num_states:
            inputs = 8 * w + (2 * w if part else 0)
            self.state = nn.Sequential(nn.Linear(inputs, 64), nn.ReLU(inplace=True), nn.Linear(64, num_states))

    def crops(self, images: Tensor, boxes: list[Tensor]) -> Tensor:
        """(P, 3, crop_size, crop_size) crops of the boxes grown by ``context``."""
        grown = []
        for b in boxes:
            wh = (b[:, 2:] - b[:, :2]).repeat(1, 2)
            grown.append(b + wh * self.context * b.new_tensor([-1.0, -1.0, 1.0, 1.0]))
        return roi_align(images, grown, self.crop_size, spatial_scale=1.0, sampling_ratio=2)

    def forward(self, x: Tensor) -> tuple[Tensor | None, Tensor | None]:
        """Part logits (P, resolution, resolution) and state logits (P, S) of crops made by :meth:`crops`
        (``head(head.crops(images, boxes))``; the crops are what :class:`CropMemory` keeps)."""
        skips = []
        for stage in self.enc:
            x = stage(x)
            skips.append(x)
            x = F.max_pool2d(x, 2)
        x = self.bottom(x)
        pooled = [x.mean((2, 3))]
        part = None
        if self.part is not None:
            y = self.up3(torch.cat([F.interpolate(x, scale_factor=2.0), skips[2]], 1))
            y = self.up2(torch.cat([F.interpolate(y, scale_factor=2.0), skips[1]], 1))
            logits = self.part(y)
            weight = logits.sigmoid()
            pooled.append((y * weight).sum((2, 3)) / weight.sum((2, 3)).clamp_min(1.0))
            part = self._box_frame(logits)
        states = self.state(torch.cat(pooled, 1)) if self.state is not None else None
        return part, states

    def _box_frame(self, logits: Tensor) -> Tensor:
        """Logits over the grown box (P, 1, s, s) resampled to the box itself: (P, resolution, resolution)."""
        s = logits.shape[-1]
        lo = s * self.context / (1 + 2 * self.context)
        box = logits.new_tensor([[lo, lo, s - lo, s - lo]]).expand(len(logits), 4)
        rois = torch.cat([torch.arange(len(logits), dtype=logits.dtype, device=logits.device)[:, None], box], 1)
        # aligned: cell j of the crop's grid spans [j, j + 1), so the box is exactly [lo, s - lo] of it (the
        # crop and torchvision's mask targets share RoIAlign's unaligned half-pixel offset in the image).
        return roi_align(logits, rois, self.resolution, spatial_scale=1.0, sampling_ratio=2, aligned=True)[:, 0]


class CropMemory(nn.Module):
    """The last ``size`` crops of uncommon cars the crop head trained on, with their part targets and
    states (``model.crop_memory``), so that each training step of the crop head also sees cars of earlier
    steps, drawn at random.

    The crop head reads the image, not the backbone's features, so a stored crop is as good an input
    later as when it was made. The memory is a ring of tensors (float16 crops, 2 MB per 100 crops of
    64 px) held as the module's extra state, not as buffers: checkpoints carry it (a dict of tensors, read
    with ``weights_only``) and a resumed fit continues with it, but DDP, which copies every buffer from
    rank 0 to the other ranks before each forward pass, leaves each rank its own cars. ``.to()`` and the
    other moves apply to it as to a buffer.
    """

    RING = ("crops", "parts", "states", "written")

    def __init__(self, size: int, crop_size: int, resolution: int, num_states: int):
        super().__init__()
        if size < 1:
            raise ValueError(f"model.crop_memory: expected >= 1 crops (0: no memory), got {size}")
        self.crops = torch.zeros(size, 3, crop_size, crop_size, dtype=torch.float16)
        self.parts = torch.zeros(size, resolution, resolution, dtype=torch.float16)
        self.states = torch.zeros(size, max(num_states, 1), dtype=torch.uint8)
        self.written = torch.zeros((), dtype=torch.int64)

    def _apply(self, fn, recurse: bool = True):
        super()._apply(fn, recurse)
        for name in self.RING:
            setattr(self, name, fn(getattr(self, name)))
        return self

    def get_extra_state(self) -> dict[str, Tensor]:
        return {name: getattr(self, name) for name in self.RING}

    def set_extra_state(self, state: dict[str, Tensor]) -> None:
        for name in self.RING:
            mine, given = getattr(self, name), state.get(name) if isinstance(state, dict) else None
            if not isinstance(given, Tensor) or given.shape != mine.shape:
                got = tuple(given.shape) if isinstance(given, Tensor) else type(given).__name__
                raise ValueError(
                    f"crop memory: the checkpoint's {name!r} is {got}, this network's {tuple(mine.shape)} "
                    "(model.crop_memory, crop_size or the state items differ)"
                )
            mine.copy_(given)

    @property
    def size(self) -> int:
        return len(self.crops)

    def sample(self, k: int) -> tuple[Tensor, Tensor, Tensor] | None:
        """Up to ``k`` stored entries drawn at random (torch's global generator), without repeats, as
        float32 crops, parts and states; None while the memory is empty."""
        filled = min(int(self.written), self.size)
        if filled == 0 or k <= 0:
            return None
        pick = torch.randperm(filled)[:k].to(self.crops.device)
        return self.crops[pick].float(), self.parts[pick].float(), self.states[pick].float()

    @torch.no_grad()
    def add(self, crops: Tensor, parts: Tensor, states: Tensor) -> None:
        """Store (n, 3, s, s) crops with their (n, M, M) part targets and (n, S) states, overwriting the
        oldest entries."""
        n = min(len(crops), self.size)
        if n == 0:
            return
        crops, parts, states = crops[-n:], parts[-n:], states[-n:]
        slots = (int(self.written) + torch.arange(n, device=self.crops.device)) % self.size
        self.crops[slots] = crops.detach().to(self.crops.dtype)
        self.parts[slots] = parts.detach().to(self.parts.dtype)
        self.states[slots] = states.detach().round().to(self.states.dtype)
        self.written += n
