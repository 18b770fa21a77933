"""Geometric transforms of a :class:`~datamodules.sample.Sample` that keep every label consistent.

Images, instance masks, part masks, ignore masks, boxes and keypoints move together; a horizontal flip
also swaps the car's left/right state items (``augment.vocab.state_flip_permutation``) because the
mirrored car's left is the original's right. Transforms take an explicit ``np.random.Generator`` so an
augmented sample depends only on its seed.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from augment.vocab import CATEGORY_CAR, CATEGORY_CAR_UNCOMMON, PART_FLIP, state_flip_permutation
from datamodules.sample import Sample, box_from_mask

_FLIP_PERM = np.asarray(state_flip_permutation())
#: COCO-17 keypoints: left/right pairs swapped by a flip.
_COCO_FLIP = np.array([0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15])


def _resize_mask(mask: np.ndarray | None, size: tuple[int, int]) -> np.ndarray | None:
    if mask is None:
        return None
    return cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)


def resize(sample: Sample, size: tuple[int, int]) -> Sample:
    """Resize to ``size = (width, height)``; masks by nearest neighbour, boxes recomputed from masks."""
    H, W = sample.image.shape[:2]
    if tuple(size) == (W, H):
        return sample
    sx, sy = size[0] / W, size[1] / H
    image = cv2.resize(sample.image, size, interpolation=cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR)
    instances = []
    for inst in sample.instances:
        mask = _resize_mask(inst.mask, size)
        kp = None
        if inst.keypoints is not None:
            kp = inst.keypoints.copy()
            kp[:, 0] = (kp[:, 0] + 0.5) * sx - 0.5
            kp[:, 1] = (kp[:, 1] + 0.5) * sy - 0.5
        instances.append(
            replace(
                inst, mask=mask, box=box_from_mask(mask), part_mask=_resize_mask(inst.part_mask, size), keypoints=kp
            )
        )
    meta = dict(sample.meta)
    if "K" in meta:
        from augment.camera import scale_intrinsics

        meta["K"] = scale_intrinsics(meta["K"], (W, H), size)
    return replace(sample, image=image, instances=instances, ignore=_resize_mask(sample.ignore, size), meta=meta)


def crop(sample: Sample, window: tuple[int, int, int, int]) -> Sample:
    """Cut the sample to ``window = (x0, y0, x1, y1)`` (pixels, inside the image): image, masks, ignore mask,
    keypoints (those outside become invisible) and K move together; boxes are recomputed from the cut
    masks, so an instance cut away entirely has an empty mask (dropped by ``to_tensors``)."""
    H, W = sample.image.shape[:2]
    x0, y0, x1, y1 = (int(v) for v in window)
    if not (0 <= x0 < x1 <= W and 0 <= y0 < y1 <= H):
        raise ValueError(f"{sample.file_name or sample.image_id}: crop window {window} not inside {W}x{H}")
    if (x0, y0, x1, y1) == (0, 0, W, H):
        return sample

    def cut(a):
        return None if a is None else np.ascontiguousarray(a[y0:y1, x0:x1])

    instances = []
    for inst in sample.instances:
        kp = None
        if inst.keypoints is not None:
            kp = np.array(inst.keypoints, dtype=np.float32, copy=True)
            kp[:, 0] -= x0
            kp[:, 1] -= y0
            out = (kp[:, 0] < -0.5) | (kp[:, 0] > x1 - x0 - 0.5) | (kp[:, 1] < -0.5) | (kp[:, 1] > y1 - y0 - 0.5)
            kp[out] = 0.0
        mask = cut(inst.mask)
        instances.append(replace(inst, mask=mask, box=box_from_mask(mask), part_mask=cut(inst.part_mask), keypoints=kp))
    meta = dict(sample.meta)
    if "K" in meta:
        K = np.array(meta["K"], dtype=np.float64, copy=True)
        K[0, 2] -= x0
        K[1, 2] -= y0
        meta["K"] = K
    meta["crop"] = [x0, y0, x1, y1]
    return replace(sample, image=cut(sample.image), instances=instances, ignore=cut(sample.ignore), meta=meta)


def zoom_window(
    shape: tuple[int, int], box: np.ndarray, factor: float, rng: np.random.Generator
) -> tuple[int, int, int, int]:
    """A window of 1/``factor`` of an image of ``shape = (H, W)`` (same aspect), at a random position that
    holds ``box`` (x0, y0, x1, y1) whole when it fits, else centred on it; always inside the image."""
    H, W = shape
    w, h = max(1, int(round(W / factor))), max(1, int(round(H / factor)))

    def start(lo: float, hi: float, size: int, limit: int) -> int:
        # positions whose window holds [lo, hi]: [hi - size, lo]; empty when the box is the larger
        a, b = int(np.ceil(hi)) - size, int(np.floor(lo))
        a, b = max(0, a), min(limit - size, b)
        if a <= b:
            return int(rng.integers(a, b + 1))
        return int(np.clip(round((lo + hi - size) / 2), 0, limit - size))

    x0 = start(float(box[0]), float(box[2]), w, W)
    y0 = start(float(box[1]), float(box[3]), h, H)
    return x0, y0, x0 + w, y0 + h


def _flip_extra(extra: dict) -> dict:
    """An interaction record names the car's own part: the mirrored car's ``door_fl`` is the original's
    ``door_fr`` (``augment.vocab.PART_FLIP``)."""
    rec = extra.get("interaction")
    if not rec or rec.get("part") not in PART_FLIP:
        return extra
    return {**extra, "interaction": {**rec, "part": PART_FLIP[rec["part"]]}}


def hflip(sample: Sample) -> Sample:
    """Mirror left-right: masks, boxes, keypoints (with COCO left/right swap), state items and the parts
    of interaction records."""
    W = sample.image.shape[1]
    instances = []
    for inst in sample.instances:
        kp = None
        if inst.keypoints is not None:
            kp = inst.keypoints[_COCO_FLIP].copy()
            kp[:, 0] = W - 1 - kp[:, 0]
        box = inst.box.copy()
        box[[0, 2]] = W - inst.box[[2, 0]]
        instances.append(
            replace(
                inst,
                mask=inst.mask[:, ::-1].copy(),
                box=box,
                part_mask=None if inst.part_mask is None else inst.part_mask[:, ::-1].copy(),
                states=np.asarray(inst.states)[_FLIP_PERM].copy(),
                keypoints=kp,
                extra=_flip_extra(inst.extra),
            )
        )
    meta = dict(sample.meta)
    meta["flipped"] = not meta.get("flipped", False)
    return replace(
        sample,
        image=sample.image[:, ::-1].copy(),
        instances=instances,
        ignore=None if sample.ignore is None else sample.ignore[:, ::-1].copy(),
        meta=meta,
    )


class TrainTransform:
    """Optionally zoom on a car, resize to a fixed size, flip with probability ``flip_prob`` (the paper
    trains without flips: 0).

    ``zoom_prob``: probability of cutting the sample, before the resize, to a window of 1/s of the image
    (s drawn uniformly in ``zoom_range``, same aspect) that holds one car whole: an uncommon-state car
    (category 2, the edited ones) when the sample has one, else any car. The car then reaches the network at
    up to s times the resolution the full image gives it, from the source pixels (the edit is made at the
    source size), which the part mask and state heads need on small training images. 0 (the default) draws
    nothing from ``rng``: samples are then exactly those of a transform without zoom.
    """

    def __init__(
        self,
        size: tuple[int, int] | list[int] | None = None,
        flip_prob: float = 0.0,
        zoom_prob: float = 0.0,
        zoom_range: tuple[float, float] | list[float] = (1.0, 2.0),
    ):
        self.size = None if size is None else (int(size[0]), int(size[1]))
        self.flip_prob = float(flip_prob)
        self.zoom_prob = float(zoom_prob)
        lo, hi = (float(v) for v in zoom_range)
        if not 0.0 <= self.zoom_prob <= 1.0:
            raise ValueError(f"zoom_prob: expected a probability in [0, 1], got {zoom_prob}")
        if not 1.0 <= lo <= hi:
            raise ValueError(f"zoom_range: expected [lo, hi] with 1 <= lo <= hi, got {list(zoom_range)}")
        self.zoom_range = (lo, hi)

    def zoom(self, sample: Sample, rng: np.random.Generator) -> Sample:
        """The sample cut around one of its cars (see the class), or as it is when it has no car."""
        cars = [i for i in sample.instances if i.category_id in (CATEGORY_CAR, CATEGORY_CAR_UNCOMMON) and i.mask.any()]
        uncommon = [i for i in cars if i.category_id == CATEGORY_CAR_UNCOMMON]
        pool = uncommon or cars
        if not pool:
            return sample
        target = pool[int(rng.integers(len(pool)))]
        factor = float(rng.uniform(*self.zoom_range))
        return crop(sample, zoom_window(sample.image.shape[:2], target.box, factor, rng))

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        if self.zoom_prob > 0 and rng.random() < self.zoom_prob:
            sample = self.zoom(sample, rng)
        if self.size is not None:
            sample = resize(sample, self.size)
        if self.flip_prob > 0 and rng.random() < self.flip_prob:
            sample = hflip(sample)
        return sample
