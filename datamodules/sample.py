"""The labelled sample every dataset produces, and its conversion to detection tensors.

Data flows one way: a dataset reads (or an edit makes) a :class:`Sample` of numpy arrays; transforms act on
it; :func:`to_tensors` turns it into the ``(image, target)`` pair the networks take.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from augment.masks import bbox_from_mask
from augment.vocab import CATEGORY_PERSON, INTERACTION_LABELS, MOVABLE_PARTS, NUM_STATES

#: COCO-17 keypoints per person.
NUM_KEYPOINTS = 17


@dataclass
class Instance:
    """One labelled object.

    Attributes:
        category_id: 1 car, 2 car_uncommon, 3 person (``augment.vocab``); other datasets may use their own.
        mask: (H, W) bool instance mask (visible pixels).
        box: (4,) float32 ``x0, y0, x1, y1`` pixels (pixel edges: a one-pixel mask at column c spans c..c+1).
        part_mask: (H, W) bool union of parts in a non-default state, or None (no part, all False).
        states: (12,) uint8 state vector (``augment.vocab.STATE_ITEMS``).
        keypoints: (17, 3) float32 COCO keypoints ``x, y, v`` for persons, else None.
        extra: free-form fields carried to the output JSON (car_id, pose, interaction, ...).
    """

    category_id: int
    mask: np.ndarray
    box: np.ndarray | None = None
    part_mask: np.ndarray | None = None
    states: np.ndarray = field(default_factory=lambda: np.zeros(NUM_STATES, dtype=np.uint8))
    keypoints: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.box is None:
            self.box = box_from_mask(self.mask)


@dataclass
class Sample:
    """An image and its instances. ``image`` (H, W, 3) uint8 RGB; ``ignore`` optional (H, W) bool."""

    image: np.ndarray
    instances: list[Instance]
    image_id: int = 0
    file_name: str = ""
    ignore: np.ndarray | None = None
    meta: dict = field(default_factory=dict)


def box_from_mask(mask: np.ndarray) -> np.ndarray:
    """(4,) float32 tight ``x0, y0, x1, y1`` box of a mask in pixel-edge coordinates; zeros when empty."""
    x, y, w, h = bbox_from_mask(mask)
    return np.array([x, y, x + w, y + h], dtype=np.float32)


def interaction_rows(sample: Sample, kept: list[int]) -> np.ndarray:
    """(M, 4) int64 ``[person, vehicle, label, part]`` rows of the sample's interaction records, indexed
    into the kept instances (``kept``: sample positions of the target's instances, in order).

    A person's ``extra["interaction"]`` names its vehicle by position in the sample (``vehicle_index``, the
    augmented data) or by annotation id (``vehicle``, VUS-format COCO, matched to the instances'
    ``extra["id"]``); ``label`` and ``part`` index ``INTERACTION_LABELS`` and ``MOVABLE_PARTS``. A record
    whose person or vehicle is not kept, or whose label or part is not in the vocabulary, is left out.
    """
    row_of = {pos: row for row, pos in enumerate(kept)}
    by_id = {inst.extra["id"]: pos for pos, inst in enumerate(sample.instances) if "id" in inst.extra}
    rows = []
    for pos in kept:
        rec = sample.instances[pos].extra.get("interaction")
        if not rec:
            continue
        vehicle = rec.get("vehicle_index")
        vehicle = by_id.get(rec.get("vehicle")) if vehicle is None else int(vehicle)
        if vehicle not in row_of or rec.get("label") not in INTERACTION_LABELS or rec.get("part") not in MOVABLE_PARTS:
            continue
        label, part = INTERACTION_LABELS.index(rec["label"]), MOVABLE_PARTS.index(rec["part"])
        rows.append([row_of[pos], row_of[vehicle], label, part])
    return np.asarray(rows, dtype=np.int64).reshape(-1, 4)


def to_tensors(sample: Sample, keep_categories: tuple[int, ...] | None = None, min_area: int = 1, packed: bool = False):
    """``(image (3, H, W) uint8, target dict)`` for torchvision-style detectors (the networks' transform,
    ``vusnet.models.transform.VUSTransform``, scales uint8 to [0, 1] on the device).

    Target keys: ``boxes`` (N, 4) float32 xyxy, ``labels`` (N,) int64, ``masks`` (N, H, W) uint8,
    ``part_masks`` (N, H, W) uint8, ``states`` (N, 12) float32, ``image_id`` int64. Instances with fewer
    than ``min_area`` mask pixels (e.g. cut away by a crop) and categories not in ``keep_categories`` are
    dropped. When people are kept (``keep_categories`` None or with ``CATEGORY_PERSON``) the target also
    has ``keypoints`` (N, 17, 3) float32 COCO ``x, y, v`` (zeros for instances without keypoints) and
    ``interactions`` (M, 4) int64 (:func:`interaction_rows`).

    ``packed``: the masks as :func:`pack_masks` packs them (``packed_masks``, ``packed_part_masks``,
    ``packed_windows``, ``packed_size`` instead of ``masks`` and ``part_masks``), cut from each instance's
    own mask without making the (N, H, W) frames first; the target equals ``pack_masks`` of the unpacked one.
    """
    import torch

    if sample.image.dtype != np.uint8 or sample.image.ndim != 3 or sample.image.shape[2] != 3:
        raise ValueError(
            f"{sample.file_name or sample.image_id}: image must be (H, W, 3) uint8, "
            f"got {sample.image.shape} {sample.image.dtype}"
        )
    H, W = sample.image.shape[:2]
    for pos, inst in enumerate(sample.instances):
        for name in ("mask", "part_mask"):
            m = getattr(inst, name)
            if m is not None and np.shape(m) != (H, W):
                raise ValueError(
                    f"{sample.file_name or sample.image_id}: instance {pos} {name} is {np.shape(m)}, "
                    f"the image is {(H, W)}"
                )
    kept = [
        pos
        for pos, inst in enumerate(sample.instances)
        if (keep_categories is None or inst.category_id in keep_categories) and np.count_nonzero(inst.mask) >= min_area
    ]
    keep = [sample.instances[pos] for pos in kept]
    n = len(keep)
    if packed:
        boxes = [box_from_mask(inst.mask) for inst in keep]
        masks_out = _packed_from_instances(keep, boxes, (H, W))
    else:
        masks = np.zeros((n, H, W), dtype=np.uint8)
        parts = np.zeros((n, H, W), dtype=np.uint8)
        for i, inst in enumerate(keep):
            masks[i] = inst.mask
            if inst.part_mask is not None:
                parts[i] = inst.part_mask & inst.mask
        boxes = [box_from_mask(m) for m in masks]
        masks_out = {"masks": torch.from_numpy(masks), "part_masks": torch.from_numpy(parts)}
    target = {
        "boxes": torch.as_tensor(np.stack(boxes) if n else np.zeros((0, 4)), dtype=torch.float32),
        "labels": torch.as_tensor([inst.category_id for inst in keep], dtype=torch.int64),
        **masks_out,
        "states": torch.as_tensor(
            np.stack([inst.states for inst in keep]) if n else np.zeros((0, NUM_STATES)), dtype=torch.float32
        ),
        "image_id": torch.tensor(int(sample.image_id), dtype=torch.int64),
    }
    if keep_categories is None or CATEGORY_PERSON in keep_categories:
        keypoints = np.zeros((n, NUM_KEYPOINTS, 3), dtype=np.float32)
        for i, inst in enumerate(keep):
            if inst.keypoints is not None:
                keypoints[i] = np.asarray(inst.keypoints, dtype=np.float32).reshape(NUM_KEYPOINTS, 3)
        target["keypoints"] = torch.from_numpy(keypoints)
        target["interactions"] = torch.from_numpy(interaction_rows(sample, kept))
    image = torch.from_numpy(np.ascontiguousarray(sample.image.transpose(2, 0, 1)))
    return image, target


def _packed_from_instances(keep: list[Instance], boxes: list[np.ndarray], size: tuple[int, int]) -> dict:
    """The packed mask keys of :func:`pack_masks` for instances whose ``boxes`` are their masks' boxes: each
    window is the box (integer pixel edges), which holds the whole mask and its part."""
    import torch

    windows = [tuple(int(v) for v in b) for b in boxes]
    masks, parts = [], []
    for inst, (x0, y0, x1, y1) in zip(keep, windows, strict=True):
        m = inst.mask[y0:y1, x0:x1]
        masks.append(m.reshape(-1))
        if inst.part_mask is None:
            parts.append(np.zeros(m.size, dtype=bool))
        else:
            parts.append((inst.part_mask[y0:y1, x0:x1] & m).reshape(-1))

    def flat(chunks):
        return torch.from_numpy(np.concatenate(chunks).astype(np.uint8) if chunks else np.zeros(0, np.uint8))

    return {
        "packed_masks": flat(masks),
        "packed_part_masks": flat(parts),
        "packed_windows": windows,
        "packed_size": size,
    }


def collate(batch):
    """List of (image, target) -> (list of images, list of targets): detection batches keep sizes apart."""
    images, targets = zip(*batch, strict=True)
    return list(images), list(targets)


#: Full-frame (N, H, W) masks of a target that :func:`pack_masks` packs.
MASK_KEYS = ("masks", "part_masks")


def pack_masks(target: dict) -> dict:
    """The target with its (N, H, W) ``masks`` and ``part_masks`` cut to each instance's window.

    A mask is zero outside its instance's box, so only the box's pixels travel: at 1333x1068 with ten cars
    0.68 MB instead of 28.1 MB through a DataLoader worker's queue and the host-to-device copy, where
    full-frame masks outweigh the uint8 image several times. The window of instance i is its box
    rounded outwards, or the whole image when a mask has pixels outside its box (a target whose boxes do
    not come from its masks). :func:`unpack_masks` restores the masks exactly. Returns a new dict; a
    target without masks is returned as it is.
    """
    import torch

    masks = target.get("masks")
    if masks is None or masks.dim() != 3:
        return target
    n, H, W = masks.shape
    boxes = target["boxes"]
    windows = []
    for i in range(n):
        x0, y0, x1, y1 = boxes[i].tolist()
        x0, y0 = max(0, min(W, int(np.floor(x0)))), max(0, min(H, int(np.floor(y0))))
        x1, y1 = max(x0, min(W, int(np.ceil(x1)))), max(y0, min(H, int(np.ceil(y1))))
        windows.append((x0, y0, x1, y1))
    out = {k: v for k, v in target.items() if k not in MASK_KEYS}
    present = [k for k in MASK_KEYS if k in target and tuple(target[k].shape) == (n, H, W)]
    # numpy counts (torch's CPU reductions of uint8 are ~100x slower): nonzero pixels outside the window?
    arrays = {k: target[k].detach().cpu().numpy() for k in present}
    for i, (x0, y0, x1, y1) in enumerate(windows):
        if any(np.count_nonzero(a[i, y0:y1, x0:x1]) != np.count_nonzero(a[i]) for a in arrays.values()):
            windows[i] = (0, 0, W, H)
    for k in present:
        crops = [target[k][i, y0:y1, x0:x1].reshape(-1) for i, (x0, y0, x1, y1) in enumerate(windows)]
        out[f"packed_{k}"] = torch.cat(crops) if crops else target[k].new_zeros(0)
    for k in MASK_KEYS:
        if k in target and k not in present:
            out[k] = target[k]  # not (N, H, W): left as it is
    out["packed_windows"] = windows
    out["packed_size"] = (H, W)
    return out


def unpack_masks(target: dict) -> dict:
    """Inverse of :func:`pack_masks`, on the device the packed pixels are on; other targets unchanged."""
    if "packed_windows" not in target:
        return target
    out = {k: v for k, v in target.items() if k not in ("packed_windows", "packed_size")}
    H, W = target["packed_size"]
    windows = target["packed_windows"]
    for k in MASK_KEYS:
        flat = out.pop(f"packed_{k}", None)
        if flat is None:
            continue
        full = flat.new_zeros((len(windows), H, W))
        offset = 0
        for i, (x0, y0, x1, y1) in enumerate(windows):
            size = (y1 - y0) * (x1 - x0)
            full[i, y0:y1, x0:x1] = flat[offset : offset + size].view(y1 - y0, x1 - x0)
            offset += size
        out[k] = full
    return out


def collate_packed(batch):
    """:func:`collate` with every target's masks packed (:func:`pack_masks`): what DataLoader workers hand
    the training process; :func:`unpack_masks` runs after the batch reached its device."""
    images, targets = collate(batch)
    return images, [pack_masks(t) for t in targets]


def unpack_batch(batch):
    """``(images, targets)`` with every target's masks unpacked (:func:`unpack_masks`); a batch of another
    shape is returned as it is."""
    if not (isinstance(batch, tuple | list) and len(batch) == 2 and isinstance(batch[1], list | tuple)):
        return batch
    images, targets = batch
    return images, [unpack_masks(t) if isinstance(t, dict) else t for t in targets]
