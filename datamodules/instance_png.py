"""Cityscapes and KITTI instance-segmentation layouts, read as car instances.

Both encode instances in a PNG of ids: Cityscapes ``gtFine/<split>/<city>/<name>_gtFine_instanceIds.png``
(``id = class * 1000 + k``; below 1000 a class without instances), KITTI semantics
``training/instance/<name>.png`` (uint16, ``class = id // 256``, ``k = id % 256``). The car class is 26 in
both (Cityscapes label ids). Every car is category 1 (``car``): these datasets serve the paper's
car-instance pre-training of the main backbone and the real-image comparison.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from augment.io import ImageReadError
from augment.io import read_image as strict_read_image
from augment.vocab import CATEGORY_CAR
from datamodules.apollocar3d import ApolloDataError, read_image
from datamodules.sample import Instance, Sample

CAR_LABEL_ID = 26


def _read_ids(path: Path) -> np.ndarray:
    try:
        ids = strict_read_image(path, cv2.IMREAD_UNCHANGED, rgb=False)
    except ImageReadError as e:
        raise ApolloDataError(f"{e} (instance id image)") from None
    if ids.ndim != 2:
        raise ApolloDataError(f"{path}: instance id image must have one channel, got shape {ids.shape}")
    return ids.astype(np.int64)


def _instances(ids: np.ndarray, divisor: int, min_pixels: int) -> list[Instance]:
    out = []
    for v in np.unique(ids):
        if v // divisor != CAR_LABEL_ID or (divisor == 1000 and v < 1000):
            continue
        mask = ids == v
        if mask.sum() >= min_pixels:
            out.append(Instance(category_id=CATEGORY_CAR, mask=mask))
    return out


class CityscapesCars:
    """Cityscapes fine annotations (``leftImg8bit/`` + ``gtFine/``), car instances only."""

    def __init__(self, root: str | Path, split: str = "train", min_pixels: int = 50):
        self.root = Path(root)
        img_dir = self.root / "leftImg8bit" / split
        if not img_dir.is_dir():
            raise ApolloDataError(f"{img_dir}: missing (expected Cityscapes leftImg8bit/{split}/<city>/)")
        self.images = sorted(img_dir.glob("*/*_leftImg8bit.png"))
        self.split = split
        self.min_pixels = min_pixels

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, index: int) -> Sample:
        p = self.images[index]
        stem = p.name[: -len("_leftImg8bit.png")]
        ann = self.root / "gtFine" / self.split / p.parent.name / f"{stem}_gtFine_instanceIds.png"
        ids = _read_ids(ann)
        return Sample(
            image=read_image(p),
            instances=_instances(ids, 1000, self.min_pixels),
            image_id=index,
            file_name=str(p.relative_to(self.root)),
        )


class KittiInstanceCars:
    """KITTI semantics instance annotations (``training/image_2`` + ``training/instance``), cars only."""

    def __init__(self, root: str | Path, split: str = "training", min_pixels: int = 50):
        self.root = Path(root) / split
        if not (self.root / "instance").is_dir():
            raise ApolloDataError(f"{self.root / 'instance'}: missing (expected KITTI semantics instance PNGs)")
        self.images = sorted((self.root / "image_2").glob("*.png"))
        self.min_pixels = min_pixels

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, index: int) -> Sample:
        p = self.images[index]
        ids = _read_ids(self.root / "instance" / p.name)
        return Sample(
            image=read_image(p), instances=_instances(ids, 256, self.min_pixels), image_id=index, file_name=p.name
        )
