"""VUS-format COCO datasets: reading, writing and mask encoding.

Reads the VUS format of DESIGN.md (``segmentation_part``, 12-item ``states``, ``interaction``, person
``keypoints``) and the authors' released format (``data=editing_release``: categories 1|2, polygons,
6-item ``states``, mapped onto the first six of the 12 items). pycocotools loads both as they are.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from augment.vocab import CATEGORIES, CATEGORY_PERSON, NUM_STATES, RELEASE_STATE_ITEMS
from datamodules.apollocar3d import ApolloDataError, read_image
from datamodules.sample import Instance, Sample

log = logging.getLogger(__name__)


def encode_mask(mask: np.ndarray) -> dict:
    """(H, W) bool -> COCO compressed RLE with ``counts`` as str (JSON-ready)."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def decode_segmentation(seg, height: int, width: int, where: str) -> np.ndarray:
    """COCO ``segmentation`` (polygons, uncompressed or compressed RLE) -> (H, W) bool."""
    if seg is None or (isinstance(seg, list) and len(seg) == 0):
        return np.zeros((height, width), dtype=bool)
    try:
        if isinstance(seg, list):
            polys = [p for p in seg if len(p) >= 6]
            if not polys:
                return np.zeros((height, width), dtype=bool)
            rle = mask_utils.merge(mask_utils.frPyObjects(polys, height, width))
        elif isinstance(seg, dict) and isinstance(seg.get("counts"), list):
            rle = mask_utils.frPyObjects(seg, height, width)
        elif isinstance(seg, dict):
            rle = dict(seg)
            if isinstance(rle["counts"], str):
                rle["counts"] = rle["counts"].encode("ascii")
        else:
            raise TypeError(type(seg).__name__)
        m = mask_utils.decode(rle)
    except Exception as e:  # pycocotools raises a variety of errors for malformed input
        raise ApolloDataError(f"{where}: undecodable segmentation ({type(e).__name__}: {e})") from None
    if m.shape[:2] != (height, width):
        raise ApolloDataError(f"{where}: segmentation size {m.shape[:2]} != image size {(height, width)}")
    return m.astype(bool)


def read_states(value, where: str) -> np.ndarray:
    """12-item state vector; a 6-item vector (the authors' release) fills the first six items."""
    if value is None:
        return np.zeros(NUM_STATES, dtype=np.uint8)
    arr = np.asarray(value).reshape(-1)
    if arr.size == len(RELEASE_STATE_ITEMS):
        arr = np.concatenate([arr, np.zeros(NUM_STATES - arr.size)])
    if arr.size != NUM_STATES:
        raise ApolloDataError(f"{where}: field 'states' must have 12 (or 6) items, got {arr.size}")
    if not np.all(np.isin(arr, (0, 1))):
        raise ApolloDataError(f"{where}: field 'states' must hold 0/1 values, got {arr.tolist()}")
    return arr.astype(np.uint8)


class VUSCocoDataset:
    """Samples of a VUS-format (or authors' release format) COCO JSON file.

    Args:
        ann_file: the COCO JSON.
        image_root: folder the ``file_name`` fields are relative to (default: the JSON's folder, then its
            ``images/`` subfolder).
        strict: raise on a malformed annotation instead of skipping the image with a counted reason.

    Crowd annotations (``iscrowd`` set) are not read: they are counted in ``skipped["iscrowd"]`` and logged
    once when the file is loaded.
    """

    def __init__(self, ann_file: str | Path, image_root: str | Path | None = None, strict: bool = False):
        self.ann_file = Path(ann_file)
        try:
            doc = json.loads(self.ann_file.read_text())
        except FileNotFoundError:
            raise ApolloDataError(f"{self.ann_file}: annotation file not found") from None
        except json.JSONDecodeError as e:
            raise ApolloDataError(f"{self.ann_file}: not valid JSON ({e})") from None
        for key in ("images", "annotations"):
            if not isinstance(doc.get(key), list):
                raise ApolloDataError(f"{self.ann_file}: field {key!r} must be a list")
        self.image_root = Path(image_root) if image_root else self.ann_file.parent
        self.strict = strict
        self.categories = doc.get("categories") or list(CATEGORIES)
        self.images = sorted(doc["images"], key=lambda im: im["id"])
        self.anns: dict[int, list[dict]] = {im["id"]: [] for im in self.images}
        self.skipped: Counter[str] = Counter()
        for a in doc["annotations"]:
            if a.get("image_id") not in self.anns:
                raise ApolloDataError(
                    f"{self.ann_file}: annotation {a.get('id')} refers to unknown image_id " f"{a.get('image_id')}"
                )
            if a.get("iscrowd", 0):
                self.skipped["iscrowd"] += 1
                continue
            self.anns[a["image_id"]].append(a)
        if self.skipped:
            log.warning("%s: skipped %d annotations: %s", self.ann_file, sum(self.skipped.values()), dict(self.skipped))

    def __len__(self) -> int:
        return len(self.images)

    def image_path(self, info: dict) -> Path:
        p = self.image_root / info["file_name"]
        if not p.is_file() and (self.image_root / "images" / info["file_name"]).is_file():
            p = self.image_root / "images" / info["file_name"]
        return p

    def __getitem__(self, index: int) -> Sample:
        info = self.images[index]
        image = read_image(self.image_path(info))
        H, W = image.shape[:2]
        if (info.get("height", H), info.get("width", W)) != (H, W):
            raise ApolloDataError(
                f"{self.ann_file}: image {info['id']} ({info['file_name']}) is {W}x{H}, "
                f"annotation says {info.get('width')}x{info.get('height')}"
            )
        instances = []
        for a in self.anns[info["id"]]:
            where = f"{self.ann_file}: annotation {a.get('id')}"
            mask = decode_segmentation(a.get("segmentation"), H, W, where + " field 'segmentation'")
            part = decode_segmentation(a.get("segmentation_part"), H, W, where + " field 'segmentation_part'")
            kp = a.get("keypoints")
            extra = {k: a[k] for k in ("id", "car_id", "pose", "interaction") if k in a}
            instances.append(
                Instance(
                    category_id=int(a["category_id"]),
                    mask=mask,
                    part_mask=part if part.any() else None,
                    states=read_states(a.get("states"), where),
                    keypoints=None if not kp else np.asarray(kp, dtype=np.float32).reshape(-1, 3),
                    extra=extra,
                )
            )
        return Sample(image=image, instances=instances, image_id=int(info["id"]), file_name=info["file_name"])


def write_vus_coco(samples: list[Sample], path: str | Path, image_sizes: list[tuple[int, int]] | None = None) -> dict:
    """Write samples (file names relative to ``path``'s folder) as VUS-format COCO JSON; returns the doc."""
    images, annotations = [], []
    next_id = 1
    for k, s in enumerate(samples):
        H, W = s.image.shape[:2] if image_sizes is None else image_sizes[k]
        images.append({"id": int(s.image_id), "file_name": s.file_name, "width": int(W), "height": int(H)})
        # An interaction names its vehicle by index in the sample ("vehicle_index"): map it to an id.
        ids = {i: next_id + i for i in range(len(s.instances))}
        for i, inst in enumerate(s.instances):
            area = int(inst.mask.sum())
            if area == 0:
                continue
            x0, y0, x1, y1 = (float(v) for v in inst.box)
            ann = {
                "id": ids[i],
                "image_id": int(s.image_id),
                "category_id": int(inst.category_id),
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": area,
                "iscrowd": 0,
                "segmentation": encode_mask(inst.mask),
            }
            if inst.category_id != CATEGORY_PERSON:
                pm = inst.part_mask if inst.part_mask is not None else None
                ann["segmentation_part"] = encode_mask(pm & inst.mask) if pm is not None and pm.any() else []
                ann["states"] = [int(v) for v in inst.states]
            if inst.keypoints is not None:
                ann["keypoints"] = [float(v) for v in np.asarray(inst.keypoints).reshape(-1)]
                ann["num_keypoints"] = int((np.asarray(inst.keypoints)[:, 2] > 0).sum())
            ann.update({k: v for k, v in inst.extra.items() if k not in ("id", "interaction")})
            inter = inst.extra.get("interaction")
            if inter is not None:
                inter = dict(inter)
                if "vehicle_index" in inter:
                    inter["vehicle"] = ids[int(inter.pop("vehicle_index"))]
                ann["interaction"] = inter
            annotations.append(ann)
        next_id += len(s.instances)
    doc = {"images": images, "annotations": annotations, "categories": list(CATEGORIES)}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return doc
