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

from augment.vocab import PART_FLIP, state_flip_permutation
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
    """Resize to a fixed size and flip with probability ``flip_prob`` (the paper trains without flips: 0)."""

    def __init__(self, size: tuple[int, int] | list[int] | None = None, flip_prob: float = 0.0):
        self.size = None if size is None else (int(size[0]), int(size[1]))
        self.flip_prob = float(flip_prob)

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        if self.size is not None:
            sample = resize(sample, self.size)
        if self.flip_prob > 0 and rng.random() < self.flip_prob:
            sample = hflip(sample)
        return sample
