"""VUS-format COCO datasets: reading, writing and mask encoding.

Reads the VUS format of DESIGN.md (``segmentation_part``, 12-item ``states``, ``interaction``, person
``keypoints``) and the authors' released format (``data=editing_release``: categories 1|2, polygons,
6-item ``states``, mapped onto the first six of the 12 items). pycocotools loads both as they are.
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from augment.io import write_json
from augment.vocab import (
    CATEGORIES,
    CATEGORY_PERSON,
    INTERACTION_LABELS,
    NUM_STATES,
    PART_NAMES,
    RELEASE_STATE_ITEMS,
)
from datamodules.apollocar3d import ApolloDataError, read_image
from datamodules.sample import Instance, Sample

log = logging.getLogger(__name__)


def encode_mask(mask: np.ndarray) -> dict:
    """(H, W) bool -> COCO compressed RLE with ``counts`` as str (JSON-ready)."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


#: Polygon vertices, boxes and keypoints may lie at most this many image sizes outside the image; a
#: coordinate beyond it (or NaN/inf) is refused before it reaches pycocotools, whose polygon rasteriser
#: allocates memory in proportion to the coordinates (a NaN polygon grew vusnet-eval to ~24 GB).
COORD_MARGIN = 1.0

#: COCO-17 person keypoints (``keypoints`` holds 17 x (x, y, visibility)).
NUM_KEYPOINTS = 17

#: Fields every annotation must have.
REQUIRED_ANNOTATION_FIELDS = ("id", "image_id", "category_id", "segmentation")


def _is_int(v) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def _check_coords(values, height: int | None, width: int | None, what: str) -> str | None:
    """Reason why the flat ``[x0, y0, x1, y1, ...]`` list is not finite pixel coordinates near the image."""
    if not isinstance(values, list | tuple) or not all(_is_number(v) for v in values):
        return f"{what} must be a list of numbers"
    arr = np.asarray(values, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        return f"{what} has a non-finite value ({arr[bad[0]]}) at index {int(bad[0])}"
    if height is None or width is None or arr.size == 0:
        return None
    xs, ys = arr[0::2], arr[1::2]
    lo_x, hi_x = -COORD_MARGIN * width, (1 + COORD_MARGIN) * width
    lo_y, hi_y = -COORD_MARGIN * height, (1 + COORD_MARGIN) * height
    if xs.min() < lo_x or xs.max() > hi_x or ys.min() < lo_y or ys.max() > hi_y:
        return (
            f"{what} has coordinates x {xs.min():g}..{xs.max():g}, y {ys.min():g}..{ys.max():g}, "
            f"far outside the {width}x{height} image (allowed x {lo_x:g}..{hi_x:g}, y {lo_y:g}..{hi_y:g})"
        )
    return None


def rle_string_counts(counts: str) -> list[int] | str:
    """Run lengths of a COCO compressed RLE ``counts`` string, or the reason it is malformed.

    The format (pycocotools ``rleFrString``): each run is a little-endian sequence of 5-bit groups stored
    as ``chr(48 + group)``, bit 0x20 meaning "more groups follow", bit 0x10 of the last group the sign;
    runs after the second are stored as differences to the run two before.
    """
    runs: list[int] = []
    pos, n = 0, len(counts)
    while pos < n:
        value, shift, more = 0, 0, True
        while more:
            if pos >= n:
                return f"counts string ends inside run {len(runs)} (cut short?)"
            c = ord(counts[pos]) - 48
            if not 0 <= c < 64:
                return f"counts has character {counts[pos]!r} at position {pos}, outside the RLE alphabet"
            value |= (c & 0x1F) << (5 * shift)
            more = bool(c & 0x20)
            pos += 1
            shift += 1
            if not more and (c & 0x10):
                value |= -1 << (5 * shift)
        if len(runs) > 2:
            value += runs[-2]
        if value < 0:
            return f"counts decode to a negative run length ({value}) at run {len(runs)}"
        runs.append(value)
    return runs


def check_segmentation(seg, height: int | None, width: int | None) -> str | None:
    """Reason why a COCO ``segmentation`` value is unsafe or wrong for an image of ``height x width``
    (None when it is valid). Polygons: lists of >= 3 finite points near the image. RLE: ``size`` equal to
    the image's, ``counts`` a list of non-negative ints or a compressed string, runs summing to H*W."""
    if seg is None or (isinstance(seg, list) and len(seg) == 0):
        return None
    if isinstance(seg, list):
        for k, poly in enumerate(seg):
            if not isinstance(poly, list):
                return f"polygon {k} must be a list of numbers, got {type(poly).__name__}"
            if len(poly) % 2 or len(poly) < 6:
                return f"polygon {k} must have an even number >= 6 of coordinates (3 points), got {len(poly)}"
            reason = _check_coords(poly, height, width, f"polygon {k}")
            if reason:
                return reason
        return None
    if not isinstance(seg, dict):
        return f"must be polygons (a list) or RLE (an object), got {type(seg).__name__}"
    size, counts = seg.get("size"), seg.get("counts")
    if not (isinstance(size, list) and len(size) == 2 and all(_is_int(v) and v > 0 for v in size)):
        return f"RLE 'size' must be [height, width] positive integers, got {size!r}"
    if height is not None and width is not None and list(size) != [height, width]:
        return f"RLE 'size' {list(size)} != image size [{height}, {width}]"
    if isinstance(counts, list):
        if not all(_is_int(v) and v >= 0 for v in counts):
            return "RLE 'counts' list must hold non-negative integers"
        runs = counts
    elif isinstance(counts, str | bytes):
        text = counts.decode("ascii", errors="replace") if isinstance(counts, bytes) else counts
        runs = rle_string_counts(text)
        if isinstance(runs, str):
            return f"RLE {runs}"
    else:
        return f"RLE 'counts' must be a string or a list of run lengths, got {type(counts).__name__}"
    total = int(sum(runs))
    if total != size[0] * size[1]:
        return f"RLE runs cover {total} pixels, the {size[1]}x{size[0]} mask has {size[0] * size[1]}"
    return None


def decode_segmentation(seg, height: int, width: int, where: str) -> np.ndarray:
    """COCO ``segmentation`` (polygons, uncompressed or compressed RLE) -> (H, W) bool.

    The value is checked by :func:`check_segmentation` before pycocotools sees it.
    """
    reason = check_segmentation(seg, height, width)
    if reason is not None:
        raise ApolloDataError(f"{where}: undecodable segmentation ({reason})")
    if seg is None or (isinstance(seg, list) and len(seg) == 0):
        return np.zeros((height, width), dtype=bool)
    try:
        if isinstance(seg, list):
            rle = mask_utils.merge(mask_utils.frPyObjects(seg, height, width))
        elif isinstance(seg.get("counts"), list):
            rle = mask_utils.frPyObjects(seg, height, width)
        else:
            rle = dict(seg)
            if isinstance(rle["counts"], str):
                rle["counts"] = rle["counts"].encode("ascii")
        m = mask_utils.decode(rle)
    except Exception as e:  # pycocotools raises a variety of errors for malformed input
        raise ApolloDataError(f"{where}: undecodable segmentation ({type(e).__name__}: {e})") from None
    if m.shape[:2] != (height, width):
        raise ApolloDataError(f"{where}: segmentation size {m.shape[:2]} != image size {(height, width)}")
    return m.astype(bool)


def check_image_entry(info) -> tuple[str, str] | None:
    """``(field, reason)`` why a COCO ``images`` entry is malformed, or None. ``width``/``height`` are
    optional (the decoded image gives them) but must be positive integers when present."""
    if not isinstance(info, dict):
        return "entry", f"must be an object, got {type(info).__name__}"
    if not _is_int(info.get("id")):
        return "id", f"must be an integer, got {info.get('id')!r}"
    if not isinstance(info.get("file_name"), str) or not info["file_name"]:
        return "file_name", f"must be a non-empty string, got {info.get('file_name')!r}"
    for key in ("width", "height"):
        if key in info and not (_is_int(info[key]) and info[key] > 0):
            return key, f"must be a positive integer, got {info[key]!r}"
    return None


def _check_bbox(bbox, height: int | None, width: int | None) -> str | None:
    if not isinstance(bbox, list) or len(bbox) != 4:
        return f"must be [x, y, width, height], got {bbox!r}"
    reason = _check_coords(bbox[:2], height, width, "bbox corner")
    if reason:
        return reason
    if not all(_is_number(v) and math.isfinite(v) and v >= 0 for v in bbox[2:]):
        return f"width and height must be finite and >= 0, got {bbox[2:]!r}"
    return None


def _check_states(states) -> str | None:
    if not isinstance(states, list) or len(states) not in (NUM_STATES, len(RELEASE_STATE_ITEMS)):
        return f"must be a list of 12 (or 6) items, got {states!r}"
    if not all(_is_number(v) and v in (0, 1) for v in states):
        return f"must hold 0/1 values, got {states!r}"
    return None


def _check_keypoints(kp, height: int | None, width: int | None) -> str | None:
    if not isinstance(kp, list) or len(kp) != 3 * NUM_KEYPOINTS:
        got = len(kp) if isinstance(kp, list) else repr(kp)
        return f"must be {NUM_KEYPOINTS}x3 = {3 * NUM_KEYPOINTS} numbers, got {got}"
    reason = _check_coords([v for k, v in enumerate(kp) if k % 3 != 2], None, None, "keypoints")
    if reason:
        return reason
    if not all(v in (0, 1, 2) for v in kp[2::3]):
        return f"visibility flags must be 0, 1 or 2, got {kp[2::3]!r}"
    # Only labelled keypoints (visibility > 0) are pixel positions; unlabelled ones may hold anything finite.
    labelled = [c for k in range(NUM_KEYPOINTS) if kp[3 * k + 2] > 0 for c in kp[3 * k : 3 * k + 2]]
    return _check_coords(labelled, height, width, "labelled keypoints")


def _check_interaction(inter) -> str | None:
    if not isinstance(inter, dict):
        return f"must be an object, got {inter!r}"
    if not _is_int(inter.get("vehicle")):
        return f"'vehicle' must be an annotation id, got {inter.get('vehicle')!r}"
    if inter.get("part") not in PART_NAMES:
        return f"'part' must be one of {', '.join(PART_NAMES)}, got {inter.get('part')!r}"
    if inter.get("label") not in INTERACTION_LABELS:
        return f"'label' must be one of {', '.join(INTERACTION_LABELS)}, got {inter.get('label')!r}"
    return None


def _check_scalars(a: dict, category_ids: set[int]) -> tuple[str, str] | None:
    for key in REQUIRED_ANNOTATION_FIELDS:
        if key not in a:
            return key, "required field is missing"
    for key in ("id", "image_id", "category_id"):
        if not _is_int(a[key]):
            return key, f"must be an integer, got {a[key]!r}"
    if a["category_id"] not in category_ids:
        return "category_id", f"{a['category_id']} is not one of the file's categories {sorted(category_ids)}"
    if "area" in a and not (_is_number(a["area"]) and math.isfinite(a["area"]) and a["area"] >= 0):
        return "area", f"must be a finite number >= 0, got {a['area']!r}"
    if "iscrowd" in a and a["iscrowd"] not in (0, 1):
        return "iscrowd", f"must be 0 or 1, got {a['iscrowd']!r}"
    return None


def check_annotation(a, height: int | None, width: int | None, category_ids: set[int]) -> tuple[str, str] | None:
    """``(field, reason)`` of the first malformed value of a COCO annotation, or None when it is valid.

    Checks the required fields (:data:`REQUIRED_ANNOTATION_FIELDS`), ``category_id`` against the file's
    categories, ``area``, ``iscrowd``, ``segmentation`` / ``segmentation_part`` (:func:`check_segmentation`),
    ``bbox`` (4 finite numbers, non-negative size, near the image), ``states`` (12 or 6 items of 0/1),
    ``keypoints`` (17x3 finite, visibility 0/1/2) and ``interaction``. ``height``/``width`` None skip the
    checks that need the image size.
    """
    if not isinstance(a, dict):
        return "entry", f"must be an object, got {type(a).__name__}"
    found = _check_scalars(a, category_ids)
    if found:
        return found
    checks = {
        "segmentation": lambda v: check_segmentation(v, height, width),
        "segmentation_part": lambda v: check_segmentation(v, height, width),
        "bbox": lambda v: _check_bbox(v, height, width),
        "states": lambda v: None if v is None else _check_states(v),
        "keypoints": lambda v: None if not v else _check_keypoints(v, height, width),
        "interaction": _check_interaction,
    }
    for key, check in checks.items():
        if key in a:
            reason = check(a[key])
            if reason:
                return key, reason
    return None


def check_categories(categories, path: Path) -> set[int]:
    """The category ids of a COCO ``categories`` list; raises naming the file and entry when malformed."""
    if not isinstance(categories, list) or not categories:
        raise ApolloDataError(f"{path}: field 'categories' must be a non-empty list of {{id, name}} objects")
    ids: set[int] = set()
    for k, c in enumerate(categories):
        if not isinstance(c, dict) or not _is_int(c.get("id")) or not isinstance(c.get("name"), str):
            raise ApolloDataError(f"{path}: categories[{k}] must be {{'id': int, 'name': str}}, got {c!r}")
        if c["id"] in ids:
            raise ApolloDataError(f"{path}: categories[{k}] repeats id {c['id']}")
        ids.add(int(c["id"]))
    return ids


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
        strict: raise on the first malformed entry (evaluation: a bad ground-truth file is refused up
            front, before any metric is computed) instead of skipping it with a counted reason (training).

    Every value is checked when the file is loaded (:func:`check_image_entry`, :func:`check_annotation`),
    before pycocotools sees it; errors read ``FILE: annotation ID field 'X': reason``. Without ``strict``
    a malformed annotation is dropped (``skipped["bad_annotation"]``), a malformed image entry drops the
    image with its annotations (``skipped["bad_image_entry"]``), and an image file that cannot be read
    (missing, truncated, corrupt) is replaced by the next readable image (``skipped["unreadable_image"]``,
    counted in the process that reads it). Crowd annotations (``iscrowd`` set) are not read: they are
    counted in ``skipped["iscrowd"]``. The counts are logged once when the file is loaded.
    """

    def __init__(self, ann_file: str | Path, image_root: str | Path | None = None, strict: bool = False):
        self.ann_file = Path(ann_file)
        try:
            doc = json.loads(self.ann_file.read_text())
        except FileNotFoundError:
            raise ApolloDataError(f"{self.ann_file}: annotation file not found") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ApolloDataError(f"{self.ann_file}: not valid JSON ({e})") from None
        if not isinstance(doc, dict):
            raise ApolloDataError(f"{self.ann_file}: expected a COCO object with 'images' and 'annotations'")
        for key in ("images", "annotations"):
            if not isinstance(doc.get(key), list):
                raise ApolloDataError(f"{self.ann_file}: field {key!r} must be a list")
        self.image_root = Path(image_root) if image_root else self.ann_file.parent
        self.strict = strict
        self.categories = doc.get("categories") or list(CATEGORIES)
        category_ids = check_categories(self.categories, self.ann_file)
        self.skipped: Counter[str] = Counter()
        self.images = self._read_images(doc["images"])
        sizes = {im["id"]: (im.get("height"), im.get("width")) for im in self.images}
        self.anns: dict[int, list[dict]] = {im["id"]: [] for im in self.images}
        self._sized = {im["id"]: None not in sizes[im["id"]] for im in self.images}
        for k, a in enumerate(doc["annotations"]):
            image_id = a.get("image_id") if isinstance(a, dict) else None
            ann_id = a.get("id", f"#{k}") if isinstance(a, dict) else f"#{k}"
            if image_id in self.anns:
                found = check_annotation(a, *sizes[image_id], category_ids)
            elif _is_int(image_id) and image_id in self._dropped_images:
                continue  # counted with its image
            else:
                found = ("image_id", f"refers to unknown image_id {image_id!r}")
            if found is not None:
                self._bad(f"{self.ann_file}: annotation {ann_id} field {found[0]!r}: {found[1]}", "bad_annotation")
                continue
            if a.get("iscrowd", 0):
                self.skipped["iscrowd"] += 1
                continue
            self.anns[image_id].append(a)
        self._category_ids = category_ids
        if self.skipped:
            log.warning("%s: skipped %d entries: %s", self.ann_file, sum(self.skipped.values()), dict(self.skipped))

    def _bad(self, message: str, reason: str) -> None:
        if self.strict:
            raise ApolloDataError(message)
        if self.skipped[reason] < 5:
            log.warning("skip: %s", message)
        self.skipped[reason] += 1

    def _read_images(self, entries: list) -> list[dict]:
        images, seen = [], set()
        self._dropped_images: set[int] = set()
        for k, info in enumerate(entries):
            found = check_image_entry(info)
            if found is None and info["id"] in seen:
                found = ("id", f"repeats image id {info['id']}")
            if found is not None:
                image_id = info.get("id", f"#{k}") if isinstance(info, dict) else f"#{k}"
                self._bad(f"{self.ann_file}: image {image_id} field {found[0]!r}: {found[1]}", "bad_image_entry")
                if isinstance(info, dict) and _is_int(info.get("id")) and info["id"] not in seen:
                    self._dropped_images.add(info["id"])
                continue
            seen.add(info["id"])
            images.append(info)
        return sorted(images, key=lambda im: im["id"])

    def __len__(self) -> int:
        return len(self.images)

    def image_path(self, info: dict) -> Path:
        p = self.image_root / info["file_name"]
        if not p.is_file() and (self.image_root / "images" / info["file_name"]).is_file():
            p = self.image_root / "images" / info["file_name"]
        return p

    def __getitem__(self, index: int) -> Sample:
        if self.strict:
            return self._sample(index)
        skipped: Counter[str] = Counter()
        for step in range(len(self.images)):
            k = (index + step) % len(self.images)
            try:
                sample = self._sample(k, skipped)
            except ApolloDataError as e:  # unreadable image file or a size the annotations contradict
                self._bad(str(e), "unreadable_image")
                skipped["unreadable_image"] += 1
                continue
            sample.meta["skipped"] = dict(skipped)  # LabelledDataset reports them as skipped/<reason>
            return sample
        raise ApolloDataError(f"{self.ann_file}: no readable image (skipped: {dict(self.skipped)})")

    def _sample(self, index: int, skipped: Counter[str] | None = None) -> Sample:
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
            if not self._sized[info["id"]]:  # size-dependent checks wait for the decoded image
                found = check_annotation(a, H, W, self._category_ids)
                if found is not None:
                    self._bad(f"{where} field {found[0]!r}: {found[1]}", "bad_annotation")
                    if skipped is not None:
                        skipped["bad_annotation"] += 1
                    continue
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
    write_json(path, doc)
    return doc
