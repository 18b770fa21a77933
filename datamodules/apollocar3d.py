"""Readers for ApolloCar3D: car models (.json / old .pkl), car_poses, the dataset tree and the Kaggle variant.

Layouts read (DESIGN.md, "Facts about ApolloCar3D")::

    <root>/car_models_json/*.json | <root>/car_models/*.pkl    CAD models (faces 1-based in the files)
    <root>/camera/                                            (optional) camera intrinsics
    <root>/[<subdir>/]images/*.jpg
    <root>/[<subdir>/]car_poses/<image>.json                  [{car_id, pose, area, visible_rate}]
    <root>/[<subdir>/]split/{train,val}.txt | {train-list,validation-list}.txt
    <root>/[<subdir>/]ignore_mask/<image>.jpg
    <root>/[<subdir>/]keypoints/<image>/<image>_<k>.txt       lines "id<TAB>x<TAB>y", ids 0-65
    <root>/car_models.csv                                     (optional) the tree's own id,name,category table

Kaggle PKU/Baidu variant: ``<root>/train.csv`` (``ImageId,PredictionString`` = repeated
``model_id yaw pitch roll x y z``), ``<root>/train_images/<ImageId>.jpg``,
``<root>/camera/camera_intrinsic.txt``, ``<root>/car_models_json/``.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import pickle
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from augment.camera import APOLLO_CAMERA_5, APOLLO_CAMERA_6, APOLLO_IMAGE_SIZE, intrinsics
from augment.io import ImageReadError, write_json
from augment.io import read_image as strict_read_image
from augment.safe_pickle import NumpyOnlyUnpickler
from datamodules.apollo_models import APOLLO_CAR_MODELS

log = logging.getLogger(__name__)


class ApolloDataError(ValueError):
    """A file of an ApolloCar3D-format dataset is malformed; the message names the file and field."""


# ---------------------------------------------------------------------------------------------- models


@dataclass
class CarModel:
    """A CAD model. ``vertices`` (V, 3) float64 metres as stored; ``faces`` (F, 3) int64 0-based."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    car_type: str  # "2x" | "3x" | "SUV" | "" when unknown


def _name_to_type() -> dict[str, str]:
    return {name: car_type for name, car_type in APOLLO_CAR_MODELS.values()}


def _check_mesh(path: Path, vertices, faces, one_based: bool) -> tuple[np.ndarray, np.ndarray]:
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise ApolloDataError(f"{path}: field 'vertices' is not a numeric (V, 3) array") from None
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
        raise ApolloDataError(f"{path}: field 'vertices' must be (V, 3) with V >= 3, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ApolloDataError(f"{path}: field 'vertices' contains NaN or inf")
    try:
        f_raw = np.asarray(faces)
        f = f_raw.astype(np.int64)
    except (TypeError, ValueError):
        raise ApolloDataError(f"{path}: field 'faces' is not an integer (F, 3) array") from None
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ApolloDataError(f"{path}: field 'faces' must be (F, 3) with F >= 1, got shape {f.shape}")
    if f_raw.dtype.kind not in "iu":
        as_float = f_raw.astype(np.float64)  # a face index 1.5 must not become 1
        bad = np.flatnonzero(~(np.isfinite(as_float) & (as_float == np.round(as_float))))
        if bad.size:
            raise ApolloDataError(
                f"{path}: field 'faces' must hold integer vertex indices, got {as_float.reshape(-1)[bad[0]]} "
                f"(face {bad[0] // 3})"
            )
    if one_based:
        f = f - 1
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= v.shape[0]:
        base = 1 if one_based else 0
        raise ApolloDataError(
            f"{path}: field 'faces' has index out of range: expected {base}..{v.shape[0] - 1 + base} "
            f"({'1' if one_based else '0'}-based, {v.shape[0]} vertices), got {lo + base}..{hi + base}"
        )
    return v, f


def load_car_model(path: str | Path) -> CarModel:
    """Load an ApolloCar3D model from ``.json`` (``car_type, vertices, faces``) or an old ``.pkl``.

    Both store 1-based faces; the returned faces are 0-based. A ``.pkl`` is read with an unpickler that
    only reconstructs numpy arrays (a pickle that tries to import anything else is refused).
    """
    path = Path(path)
    name = path.stem
    if path.suffix == ".json":
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ApolloDataError(f"{path}: no such car model file") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ApolloDataError(f"{path}: not valid JSON ({e})") from None
        if not isinstance(data, dict) or "vertices" not in data or "faces" not in data:
            raise ApolloDataError(f"{path}: expected an object with fields 'vertices' and 'faces'")
        car_type = data.get("car_type", _name_to_type().get(name, ""))
    elif path.suffix == ".pkl":
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise ApolloDataError(f"{path}: no such car model file") from None
        try:
            data = NumpyOnlyUnpickler(io.BytesIO(raw), encoding="latin1").load()
        except pickle.UnpicklingError as e:
            raise ApolloDataError(f"{path}: refused to unpickle: {e}") from None
        except Exception as e:  # truncated or garbage pickles raise many kinds of errors
            raise ApolloDataError(f"{path}: not a readable car model pickle ({type(e).__name__}: {e})") from None
        if not isinstance(data, dict) or "vertices" not in data or "faces" not in data:
            raise ApolloDataError(f"{path}: expected a dict with keys 'vertices' and 'faces'")
        car_type = data.get("car_type", _name_to_type().get(name, ""))
    else:
        raise ApolloDataError(f"{path}: unknown car model format {path.suffix!r} (expected .json or .pkl)")
    if isinstance(car_type, bytes):
        car_type = car_type.decode("latin1")
    v, f = _check_mesh(path, data["vertices"], data["faces"], one_based=True)
    return CarModel(name=name, vertices=v, faces=f, car_type=str(car_type))


def save_car_model(model: CarModel, path: str | Path) -> None:
    """Write a model in ApolloCar3D JSON format (1-based faces)."""
    doc = {
        "car_type": model.car_type,
        "vertices": np.round(model.vertices, 6).tolist(),
        "faces": (np.asarray(model.faces) + 1).tolist(),
    }
    write_json(path, doc, separators=(",", ":"))


# ----------------------------------------------------------------------------------------------- poses


@dataclass
class CarPose:
    """One car of an image: ``pose`` (6,) ``[roll, pitch, yaw, x, y, z]`` radians/metres."""

    car_id: int
    pose: np.ndarray
    area: float | None = None
    visible_rate: float | None = None


def _optional_number(entry: dict, key: str, where: str) -> float | None:
    """``entry[key]`` as a finite float >= 0 (None when absent); raises naming ``where`` and the field."""
    value = entry.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise ApolloDataError(f"{where}: field {key!r} must be a finite number >= 0, got {value!r}")
    return float(value)


def parse_car_poses(data, source: str) -> list[CarPose]:
    if not isinstance(data, list):
        raise ApolloDataError(f"{source}: expected a JSON list of cars")
    cars = []
    for i, entry in enumerate(data):
        where = f"{source}: car {i}"
        if not isinstance(entry, dict):
            raise ApolloDataError(f"{where}: expected an object")
        if "car_id" not in entry:
            raise ApolloDataError(f"{where}: missing field 'car_id'")
        car_id = entry["car_id"]
        if isinstance(car_id, bool) or not isinstance(car_id, int | float) or not float(car_id).is_integer():
            raise ApolloDataError(f"{where}: field 'car_id' must be an integer, got {car_id!r}")
        car_id = int(car_id)
        try:
            pose = np.asarray(entry.get("pose"), dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ApolloDataError(f"{where}: field 'pose' must be 6 numbers") from None
        if pose.shape != (6,):
            raise ApolloDataError(f"{where}: field 'pose' must be 6 numbers, got {pose.size}")
        if not np.all(np.isfinite(pose)):
            raise ApolloDataError(f"{where}: field 'pose' contains NaN or inf: {pose.tolist()}")
        area, vis = (_optional_number(entry, key, where) for key in ("area", "visible_rate"))
        cars.append(CarPose(car_id=car_id, pose=pose, area=area, visible_rate=vis))
    return cars


def load_car_poses(path: str | Path) -> list[CarPose]:
    """Read a ``car_poses/<image>.json`` file; errors name the file and the car."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ApolloDataError(f"{path}: no such car_poses file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ApolloDataError(f"{path}: not valid JSON ({e})") from None
    return parse_car_poses(data, str(path))


def save_car_poses(cars: list[CarPose], path: str | Path, fsync: bool = True) -> None:
    """Write a car_poses JSON atomically (``fsync``: see :func:`augment.io.atomic_open`)."""
    doc = []
    for c in cars:
        d = {"car_id": int(c.car_id), "pose": [float(x) for x in c.pose]}
        if c.area is not None:
            d["area"] = float(c.area)
        if c.visible_rate is not None:
            d["visible_rate"] = float(c.visible_rate)
        doc.append(d)
    write_json(path, doc, indent=1, fsync=fsync)


# ---------------------------------------------------------------------------------------------- images


def read_image(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB through the strict reader :func:`augment.io.read_image`; raises
    :class:`ApolloDataError` naming the file when it is missing, truncated, corrupt or undecodable."""
    try:
        return strict_read_image(path)
    except ImageReadError as e:
        raise ApolloDataError(str(e)) from None


def read_keypoints(path: str | Path) -> np.ndarray:
    """(N, 3) float64 ``[id, x, y]`` rows of an ApolloCar3D keypoint file (ids 0-65)."""
    path = Path(path)
    rows = []
    for ln, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 3:
            raise ApolloDataError(f"{path}:{ln}: expected 'id<TAB>x<TAB>y', got {line!r}")
        try:
            kid, x, y = int(float(parts[0])), float(parts[1]), float(parts[2])
        except ValueError:
            raise ApolloDataError(f"{path}:{ln}: non-numeric keypoint {line!r}") from None
        if not 0 <= kid <= 65:
            raise ApolloDataError(f"{path}:{ln}: keypoint id must be 0-65, got {kid}")
        rows.append((kid, x, y))
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


# ------------------------------------------------------------------------------------------------ tree


@dataclass
class ApolloSample:
    """One image of an ApolloCar3D-format tree. ``K`` belongs to images of ``K_size`` (width, height);
    scale it (``augment.camera.scale_intrinsics``) when the stored image has another size."""

    image_id: str
    image_path: Path
    cars: list[CarPose]
    K: np.ndarray
    K_size: tuple[int, int] = APOLLO_IMAGE_SIZE
    ignore_mask_path: Path | None = None
    keypoint_dir: Path | None = None


def read_model_table(path: Path) -> dict[int, str]:
    """A tree's own ``car_models.csv`` (columns ``id,name`` at least) -> {id: name}."""
    table = {}
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or "id" not in reader.fieldnames or "name" not in reader.fieldnames:
            raise ApolloDataError(f"{path}: expected a CSV header with columns 'id' and 'name'")
        for ln, row in enumerate(reader, 2):
            try:
                table[int(row["id"])] = row["name"]
            except (TypeError, ValueError):
                raise ApolloDataError(f"{path}:{ln}: field 'id' must be an integer, got {row['id']!r}") from None
    return table


class _ModelStore:
    """car_id -> CarModel, loaded on first use from a tree's model folders."""

    def __init__(self, root: Path, table: dict[int, str]):
        self.root = root
        self.table = table
        self.dirs = [d for d in (root / "car_models_json", root / "car_models") if d.is_dir()]
        self._cache: dict[int, CarModel] = {}

    def path(self, car_id: int) -> Path | None:
        name = self.table.get(car_id)
        if name is None:
            return None
        for d in self.dirs:
            for ext in (".json", ".pkl"):
                p = d / f"{name}{ext}"
                if p.is_file():
                    return p
        return None

    def has(self, car_id: int) -> bool:
        return car_id in self._cache or self.path(car_id) is not None

    def get(self, car_id: int) -> CarModel:
        if car_id not in self._cache:
            p = self.path(car_id)
            if p is None:
                name = self.table.get(car_id)
                where = f"model {name!r}" if name else "no name in the id table"
                raise ApolloDataError(
                    f"{self.root}: no car model for car_id {car_id} ({where}; looked in "
                    f"{', '.join(str(d) for d in self.dirs) or 'car_models_json/, car_models/'})"
                )
            self._cache[car_id] = load_car_model(p)
        return self._cache[car_id]


def _model_table(root: Path) -> dict[int, str]:
    local = root / "car_models.csv"
    if local.is_file():
        return read_model_table(local)
    return {i: name for i, (name, _) in APOLLO_CAR_MODELS.items()}


def checked_intrinsics(path: Path, fx, fy, cx, cy) -> np.ndarray:
    """(3, 3) K after checking the values read from ``path``: focal lengths finite and > 0 (a zero or
    infinite focal length makes K singular, which would fail deep in the rasteriser), principal point
    finite."""
    for key, value in (("fx", fx), ("fy", fy)):
        if not (math.isfinite(value) and value > 0):
            raise ApolloDataError(f"{path}: focal length {key} must be a finite number > 0 (pixels), got {value}")
    for key, value in (("cx", cx), ("cy", cy)):
        if not math.isfinite(value):
            raise ApolloDataError(f"{path}: principal point {key} must be a finite number (pixels), got {value}")
    return intrinsics(fx, fy, cx, cy)


def _read_camera_dir(camera_dir: Path, name: str) -> tuple[np.ndarray, tuple[int, int]] | None:
    """Intrinsics from ``camera/<name>.cam`` (``fx fy cx cy`` and optionally the image ``width height``
    they belong to; the ApolloCar3D size otherwise)."""
    for cand in (camera_dir / f"{name}.cam", camera_dir / f"{name}.txt"):
        if cand.is_file():
            nums = [float(x) for x in re.findall(_NUMBER, cand.read_text(), re.IGNORECASE)]
            if len(nums) in (4, 6):
                size = (int(nums[4]), int(nums[5])) if len(nums) == 6 else APOLLO_IMAGE_SIZE
                if len(nums) == 6 and not all(v > 0 and v == int(v) for v in nums[4:]):
                    raise ApolloDataError(f"{cand}: image width/height must be positive integers, got {nums[4:]}")
                return checked_intrinsics(cand, *nums[:4]), size
            raise ApolloDataError(f"{cand}: expected numbers 'fx fy cx cy [width height]', got {len(nums)}")
    return None


#: A number in a camera file, including ``inf`` and ``nan`` so that they are refused rather than skipped.
_NUMBER = r"[-+]?(?:(?<![a-z])(?:inf(?:inity)?|nan)(?![a-z])|\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)"


class ApolloCar3DTree:
    """An ApolloCar3D-format dataset tree (the real release, its sample, or the built-in synthetic world).

    Args:
        root: folder holding ``car_models_json/`` or ``car_models/``.
        split: ``train`` or ``val`` (reads ``split/train.txt`` / ``train-list.txt`` or ``val.txt`` /
            ``validation-list.txt``); ``all`` takes every image with a car_poses file.
        subdir: folder under ``root`` with ``images/`` etc.; found automatically when omitted.
        strict: raise on a bad image entry instead of skipping it with a counted reason.

    Images whose car_poses file is malformed, or that name a car_id without a model, are skipped (or
    raise with ``strict``); ``skipped`` counts the reasons.
    """

    def __init__(self, root: str | Path, split: str = "train", subdir: str | None = None, strict: bool = False):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ApolloDataError(f"{self.root}: dataset root does not exist")
        self.data_dir = self._find_data_dir(subdir)
        self.split = split
        self.strict = strict
        self.models = _ModelStore(self.root, _model_table(self.root))
        self.skipped: Counter[str] = Counter()
        self.K, self.K_size = self._camera()
        self.samples: list[ApolloSample] = []
        for image_id in self._split_ids(split):
            sample = self._make_sample(image_id)
            if sample is not None:
                self.samples.append(sample)
        if self.skipped:
            log.warning(
                "%s [%s]: skipped %d images: %s", self.root, split, sum(self.skipped.values()), dict(self.skipped)
            )

    def _find_data_dir(self, subdir: str | None) -> Path:
        if subdir:
            d = self.root / subdir
            if not (d / "images").is_dir():
                raise ApolloDataError(f"{d}: no images/ folder")
            return d
        if (self.root / "images").is_dir():
            return self.root
        for d in sorted(self.root.iterdir()):
            if d.is_dir() and (d / "images").is_dir() and (d / "car_poses").is_dir():
                return d
        raise ApolloDataError(f"{self.root}: no images/ and car_poses/ folders here or one level below")

    def _camera(self) -> tuple[np.ndarray, tuple[int, int]]:
        for cam_dir in (self.root / "camera", self.data_dir / "camera"):
            if cam_dir.is_dir():
                found = _read_camera_dir(cam_dir, "Camera_5")
                if found is not None:
                    return found
        return APOLLO_CAMERA_5.copy(), APOLLO_IMAGE_SIZE

    def _split_ids(self, split: str) -> list[str]:
        poses_dir = self.data_dir / "car_poses"
        if split == "all":
            return sorted(p.stem for p in poses_dir.glob("*.json"))
        names = {"train": ("train.txt", "train-list.txt"), "val": ("val.txt", "validation-list.txt")}
        if split not in names:
            raise ApolloDataError(f"split must be 'train', 'val' or 'all', got {split!r}")
        for name in names[split]:
            p = self.data_dir / "split" / name
            if p.is_file():
                ids = [Path(line.strip()).stem for line in p.read_text().splitlines() if line.strip()]
                return ids
        raise ApolloDataError(
            f"{self.data_dir / 'split'}: no split list for {split!r} (expected one of {', '.join(names[split])})"
        )

    def _skip(self, reason: str, message: str) -> None:
        if self.strict:
            raise ApolloDataError(message)
        self.skipped[reason] += 1
        log.debug("skip: %s", message)

    def _make_sample(self, image_id: str) -> ApolloSample | None:
        pose_path = self.data_dir / "car_poses" / f"{image_id}.json"
        image_path = self.data_dir / "images" / f"{image_id}.jpg"
        if not image_path.is_file():
            alt = next(iter(sorted((self.data_dir / "images").glob(f"{image_id}.*"))), None)
            if alt is None:
                self._skip("missing_image", f"{image_path}: image listed in the split is missing")
                return None
            image_path = alt
        try:
            cars = load_car_poses(pose_path)
        except ApolloDataError as e:
            self._skip("bad_car_poses", str(e))
            return None
        for c in cars:
            if not self.models.has(c.car_id):
                self._skip("missing_model", f"{pose_path}: car_id {c.car_id} has no car model in {self.root}")
                return None
        ignore = self.data_dir / "ignore_mask" / f"{image_id}.jpg"
        kp = self.data_dir / "keypoints" / image_id
        return ApolloSample(
            image_id=image_id,
            image_path=image_path,
            cars=cars,
            K=self.K.copy(),
            K_size=self.K_size,
            ignore_mask_path=ignore if ignore.is_file() else None,
            keypoint_dir=kp if kp.is_dir() else None,
        )

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> ApolloSample:
        return self.samples[index]

    def model(self, car_id: int) -> CarModel:
        return self.models.get(car_id)

    def model_name(self, car_id: int) -> str:
        return self.models.table[car_id]

    @staticmethod
    def load_image(sample: ApolloSample) -> np.ndarray:
        return read_image(sample.image_path)

    @staticmethod
    def load_ignore_mask(sample: ApolloSample) -> np.ndarray | None:
        """(H, W) bool, True where the image is to be ignored; None when the tree has no ignore mask."""
        if sample.ignore_mask_path is None:
            return None
        try:
            m = strict_read_image(sample.ignore_mask_path, cv2.IMREAD_GRAYSCALE)
        except ImageReadError as e:
            raise ApolloDataError(f"{e} (ignore mask)") from None
        return m > 127

    @staticmethod
    def load_keypoints(sample: ApolloSample) -> dict[int, np.ndarray]:
        """{car index k: (N, 3) [id, x, y]} from ``keypoints/<image>/<image>_<k>.txt``."""
        if sample.keypoint_dir is None:
            return {}
        out = {}
        for p in sorted(sample.keypoint_dir.glob(f"{sample.image_id}_*.txt")):
            try:
                k = int(p.stem.rsplit("_", 1)[1])
            except ValueError:
                continue
            out[k] = read_keypoints(p)
        return out


# ---------------------------------------------------------------------------------------------- kaggle


def parse_prediction_string(text: str, source: str) -> list[CarPose]:
    """Kaggle ``model_id yaw pitch roll x y z`` groups -> CarPose list in ApolloCar3D pose order.

    The Kaggle names rotate about other axes ("yaw" about camera x, "pitch" about y, "roll" about z) but
    form the same matrix, so pose = [k_yaw, k_pitch, k_roll, x, y, z].
    """
    tokens = text.split()
    if len(tokens) % 7:
        raise ApolloDataError(f"{source}: PredictionString must hold groups of 7 numbers, got {len(tokens)}")
    cars = []
    for g in range(0, len(tokens), 7):
        try:
            vals = [float(t) for t in tokens[g : g + 7]]
        except ValueError:
            raise ApolloDataError(f"{source}: non-numeric PredictionString group {tokens[g:g + 7]}") from None
        if not all(math.isfinite(v) for v in vals):
            raise ApolloDataError(f"{source}: PredictionString group {g // 7} contains NaN or inf")
        mid, kyaw, kpitch, kroll, x, y, z = vals
        cars.append(CarPose(car_id=int(mid), pose=np.array([kyaw, kpitch, kroll, x, y, z])))
    return cars


def read_kaggle_intrinsics(path: Path) -> np.ndarray:
    """``camera_intrinsic.txt`` with lines like ``fx = 2304.5479;`` -> (3, 3) K."""
    vals = {}
    for line in path.read_text().splitlines():
        m = re.match(r"\s*(fx|fy|cx|cy)\s*=\s*(" + _NUMBER + ")", line, re.IGNORECASE)
        if m:
            vals[m.group(1)] = float(m.group(2))
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in vals]
    if missing:
        raise ApolloDataError(f"{path}: missing {', '.join(missing)} (expected lines like 'fx = 2304.5479;')")
    return checked_intrinsics(path, vals["fx"], vals["fy"], vals["cx"], vals["cy"])


class KagglePKUTree(ApolloCar3DTree):
    """The Kaggle "Peking University/Baidu - Autonomous Driving" layout, read into the same samples."""

    def __init__(self, root: str | Path, split: str = "all", strict: bool = False, val_fraction: float = 0.1):
        self.root = Path(root)
        csv_path = self.root / "train.csv"
        if not csv_path.is_file():
            raise ApolloDataError(f"{csv_path}: missing (the Kaggle layout needs train.csv)")
        self.data_dir = self.root
        self.split = split
        self.strict = strict
        self.models = _ModelStore(self.root, _model_table(self.root))
        self.skipped = Counter()
        cam = self.root / "camera" / "camera_intrinsic.txt"
        self.K = read_kaggle_intrinsics(cam) if cam.is_file() else APOLLO_CAMERA_5.copy()
        rows = []
        with csv_path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or not {"ImageId", "PredictionString"} <= set(reader.fieldnames):
                raise ApolloDataError(f"{csv_path}: expected columns ImageId, PredictionString")
            rows = list(reader)
        rows.sort(key=lambda r: r["ImageId"])
        n_val = int(round(len(rows) * val_fraction))
        if split == "train":
            rows = rows[n_val:]
        elif split == "val":
            rows = rows[:n_val]
        elif split != "all":
            raise ApolloDataError(f"split must be 'train', 'val' or 'all', got {split!r}")
        self.samples = []
        for row in rows:
            image_id = row["ImageId"]
            image_path = self.root / "train_images" / f"{image_id}.jpg"
            try:
                cars = parse_prediction_string(row["PredictionString"] or "", f"{csv_path}: ImageId {image_id}")
            except ApolloDataError as e:
                self._skip("bad_prediction_string", str(e))
                continue
            bad = [c.car_id for c in cars if not self.models.has(c.car_id)]
            if bad:
                self._skip("missing_model", f"{csv_path}: ImageId {image_id}: model ids {bad} have no car model")
                continue
            ignore = self.root / "train_masks" / f"{image_id}.jpg"
            self.samples.append(
                ApolloSample(
                    image_id=image_id,
                    image_path=image_path,
                    cars=cars,
                    K=self.K.copy(),
                    ignore_mask_path=ignore if ignore.is_file() else None,
                )
            )
        if self.skipped:
            log.warning("%s: skipped %d rows: %s", csv_path, sum(self.skipped.values()), dict(self.skipped))


__all__ = [
    "APOLLO_CAMERA_5",
    "APOLLO_CAMERA_6",
    "APOLLO_IMAGE_SIZE",
    "ApolloCar3DTree",
    "ApolloDataError",
    "ApolloSample",
    "CarModel",
    "CarPose",
    "KagglePKUTree",
    "load_car_model",
    "load_car_poses",
    "read_image",
    "read_keypoints",
    "save_car_model",
    "save_car_poses",
]
