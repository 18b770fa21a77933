"""On-the-fly VUS augmentation: source scenes edited per sample inside DataLoader workers.

A *source* yields :class:`augment.edit.scene.Scene` objects (an ApolloCar3D-format tree with part
annotations: the real dataset or the built-in synthetic world). :class:`AugmentedDataset` draws a scene,
edits it with ``augment.edit.edit_scene`` under a generator seeded by ``(seed, epoch, index)``, applies
the geometric transform and returns detection tensors. The same seed gives the same augmented sample
whatever the number of workers, because nothing depends on which worker runs it or in what order.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import torch

from augment.camera import scale_intrinsics
from augment.edit.edit import edit_scene
from augment.edit.sampler import EditConfig
from augment.edit.scene import Scene, SceneCar
from augment.io import ImageReadError
from augment.io import read_image as strict_read_image
from augment.parts import PartAnnotationError, load_parts
from augment.vocab import CATEGORY_CAR, CATEGORY_CAR_UNCOMMON, CATEGORY_PERSON
from datamodules.apollocar3d import ApolloCar3DTree, ApolloDataError
from datamodules.sample import Instance, Sample, to_tensors
from datamodules.transforms import TrainTransform

log = logging.getLogger(__name__)

#: Errors of a sample's files (unreadable image, broken model or annotation) that skip the sample without
#: stopping training. Other exceptions are bugs and propagate.
SAMPLE_ERRORS = (ApolloDataError, PartAnnotationError, cv2.error, OSError)

#: Stages of a training sample, in order, as :meth:`AugmentedDataset.sample` times them (``tensors`` and
#: ``collate`` are timed by their callers): read + decode, resize to the training size, scene set-up (cars,
#: models, parts), render (the z-buffer of every car, which the labels of unedited cars need too, and the
#: opened parts' re-renders), edit (part motion, invisible regions, lamps), people (VHI), labels of every car
#: (visibility for the sampler, masks, boxes, states), transform (flip), tensors, collate.
PIPELINE_STAGES = ("read", "resize", "setup", "render", "edit", "people", "labels", "transform", "tensors", "collate")

#: OpenCV's reduced decodes: a JPEG scaled by 1/f inside its DCT (several times faster than a full decode),
#: ``ceil(W / f) x ceil(H / f)`` pixels.
REDUCED_COLOR = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def decode_reduction(stored: tuple[int, int], size: tuple[int, int] | None) -> int:
    """The largest factor f of ``REDUCED_COLOR`` (1 if none) whose decode of a ``stored`` (W, H) image still
    has at least ``size`` (W, H) pixels, so the resize to ``size`` only ever shrinks."""
    if size is None:
        return 1
    for f in sorted(REDUCED_COLOR, reverse=True):
        if -(-stored[0] // f) >= size[0] and -(-stored[1] // f) >= size[1]:
            return f
    return 1


def stored_image_size(path) -> tuple[int, int] | None:
    """(W, H) from an image file's header (no decode), or None when the header can't be read (the full
    decode then reports the file)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except (OSError, UnidentifiedImageError, ValueError):
        return None


def _tock(timings: dict | None, stage: str, t0: float) -> float:
    """Add the milliseconds since ``t0`` to ``timings[stage]`` (when timings are kept); returns now."""
    t = time.perf_counter()
    if timings is not None:
        timings[stage] = timings.get(stage, 0.0) + (t - t0) * 1e3
    return t


class ApolloSceneSource:
    """Scenes from an ApolloCar3D-format tree, resized to the training size, cars with their parts.

    Args:
        root: tree root (see :class:`datamodules.apollocar3d.ApolloCar3DTree`).
        split: ``train`` | ``val`` | ``all``.
        parts_dir: folder of ``<model>.json`` part annotations (default ``<root>/parts``); a model without
            an annotation is still labelled but never edited.
        size: ``(width, height)`` the image (and K) is resized to before editing; None keeps it.
        max_images: use only the first N images (training-set size ablations).
        reduced_decode: decode JPEGs at 1/2, 1/4 or 1/8 (:func:`decode_reduction` of the size in the file's
            header) when the training size allows, then resize. Labels are rendered from the poses with the
            same K, so they are identical either way; pixels differ by the downsampling filters (a few grey
            levels, ``vusnet-bench pipeline`` reports the mean difference).
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        parts_dir: str | Path | None = None,
        size: tuple[int, int] | list[int] | None = None,
        max_images: int | None = None,
        reduced_decode: bool = True,
    ):
        self.tree = ApolloCar3DTree(root, split)
        self.reduced_decode = bool(reduced_decode)
        self.parts_dir = Path(parts_dir) if parts_dir else Path(root) / "parts"
        self.size = None if size is None else (int(size[0]), int(size[1]))
        self.max_images = max_images
        self._parts: dict[int, object] = {}
        self.missing_parts: set[str] = set()
        if len(self.tree) == 0:
            raise ApolloDataError(f"{root} [{split}]: no usable images (skipped: {dict(self.tree.skipped)})")

    def __len__(self) -> int:
        n = len(self.tree)
        return n if self.max_images is None else min(n, int(self.max_images))

    def parts(self, car_id: int):
        """The model's part annotation, or None (missing or unreadable: logged once, its cars never edited)."""
        if car_id not in self._parts:
            model = self.tree.model(car_id)
            path = self.parts_dir / f"{model.name}.json"
            self._parts[car_id] = None
            if not path.is_file():
                self.missing_parts.add(model.name)
                log.warning(
                    "%s: no part annotation for model %s: its cars are labelled, never edited",
                    self.parts_dir,
                    model.name,
                )
            else:
                try:
                    self._parts[car_id] = load_parts(path, num_faces=len(model.faces))
                except PartAnnotationError as e:
                    self.missing_parts.add(model.name)
                    log.warning(
                        "%s: unusable part annotation (%s): cars of %s are labelled, never edited", path, e, model.name
                    )
        return self._parts[car_id]

    def describe(self, index: int) -> str:
        """The image file of sample ``index`` (for messages)."""
        return str(self.tree[index].image_path)

    def _load_image(self, s) -> tuple[np.ndarray, tuple[int, int]]:
        """The image, reduced when the training size allows (:func:`decode_reduction` of the size in the
        file's header), and the (W, H) it is stored at."""
        f, stored = 1, None
        if self.reduced_decode and self.size is not None:
            stored = stored_image_size(s.image_path)
            f = 1 if stored is None else decode_reduction(stored, self.size)
        if f == 1:
            image = self.tree.load_image(s)
            return image, (int(image.shape[1]), int(image.shape[0]))
        try:
            image = strict_read_image(s.image_path, flags=REDUCED_COLOR[f])
        except ImageReadError as e:
            raise ApolloDataError(str(e)) from None
        return image, stored

    def _interpolation(self, decoded: tuple[int, int], stored: tuple[int, int]) -> int:
        """INTER_AREA, except after a reduced decode that leaves a shrink by less than 2: the decode already
        averaged the pixels, and bilinear is then ~7x faster than OpenCV's non-integer INTER_AREA at a
        mean difference of ~0.2 grey levels."""
        reduced = decoded[0] < stored[0]
        if reduced and all(t >= 0.5 * d for t, d in zip(self.size, decoded, strict=True)):
            return cv2.INTER_LINEAR
        return cv2.INTER_AREA

    def scene(self, index: int, timings: dict | None = None) -> Scene:
        """The scene of ``index`` at the training size. ``timings``: a dict that gets the milliseconds of
        ``read`` (read + decode), ``resize`` and ``setup`` (the cars with their models and parts) added."""
        t = time.perf_counter()
        s = self.tree[index]
        image, (W, H) = self._load_image(s)
        ignore = self.tree.load_ignore_mask(s)
        t = _tock(timings, "read", t)
        # The tree's K belongs to its native image size: follow the stored image, then the training size.
        K = scale_intrinsics(s.K, s.K_size, (W, H)) if tuple(s.K_size) != (W, H) else s.K
        if self.size is not None and self.size != (W, H):
            K = scale_intrinsics(K, (W, H), self.size)
        if self.size is not None and self.size != image.shape[1::-1]:
            image = cv2.resize(image, self.size, interpolation=self._interpolation(image.shape[1::-1], (W, H)))
        if self.size is not None and ignore is not None and self.size != ignore.shape[1::-1]:
            ignore = cv2.resize(ignore.astype(np.uint8), self.size, interpolation=cv2.INTER_NEAREST) > 0
        t = _tock(timings, "resize", t)
        cars = []
        for c in s.cars:
            m = self.tree.model(c.car_id)
            cars.append(
                SceneCar(
                    vertices=m.vertices,
                    faces=m.faces,
                    pose=c.pose,
                    parts=self.parts(c.car_id),
                    model=m.name,
                    car_id=c.car_id,
                    visible_rate=1.0 if c.visible_rate is None else c.visible_rate,
                    area=0.0 if c.area is None else c.area,
                )
            )
        _tock(timings, "setup", t)
        return Scene(image=image, K=K, cars=cars, ignore_mask=ignore, image_id=s.image_id)


class AugmentedDataset(torch.utils.data.Dataset):
    """Edited samples of a source, deterministic in ``(seed, epoch, index)``.

    Items are indexed by ``(epoch, index)`` tuples (see :class:`EpochIndexSampler`) or plain ints (the draw
    of epoch ``int_epoch``, 0 unless set: ``vusnet-eval split=train_edits`` evaluates a draw no fit reaches).
    A sample whose source files are broken is skipped: the next index is tried, the reason counted in
    ``skipped`` and logged with the file; training never stops on one bad sample.

    Args:
        source: a scene source (:class:`ApolloSceneSource`).
        edit: ``EditConfig`` fields (dict) or an ``EditConfig``; None -> no edits (the "existing data" rows).
        seed: base seed.
        transform: geometric transform ``(Sample, rng) -> Sample`` (default: none).
        keep_categories: categories kept in the targets (default car, car_uncommon).
    """

    def __init__(
        self,
        source,
        edit: dict | EditConfig | None = None,
        seed: int = 0,
        transform: TrainTransform | None = None,
        keep_categories=(CATEGORY_CAR, CATEGORY_CAR_UNCOMMON),
        max_retries: int = 8,
    ):
        self.source = source
        if isinstance(edit, EditConfig) or edit is None:
            self.edit = edit
        else:
            self.edit = EditConfig.from_dict(dict(edit))
        self.seed = int(seed)
        self.transform = transform
        self.keep_categories = tuple(keep_categories)
        self.max_retries = int(max_retries)
        self.skipped: Counter[str] = Counter()
        self.edit_stats: Counter[str] = Counter()
        #: Targets with packed masks (``to_tensors(packed=True)``): set by the DataModule for a fit's workers.
        self.packed = False
        #: The epoch whose draw a plain int index gets.
        self.int_epoch = 0

    def __len__(self) -> int:
        return len(self.source)

    def rng(self, epoch: int, index: int) -> np.random.Generator:
        return np.random.default_rng(np.random.SeedSequence([self.seed, int(epoch), int(index)]))

    def sample(self, epoch: int, index: int, timings: dict | None = None) -> Sample:
        """The augmented :class:`Sample` (numpy) of ``(epoch, index)``, before tensor conversion.

        ``timings``: a dict that gets the milliseconds of each stage added (``PIPELINE_STAGES`` up to
        ``transform``; the benchmark ``vusnet-bench pipeline`` reads them). Timing changes no output.
        """
        rng = self.rng(epoch, index)
        scene = self.source.scene(index) if timings is None else self.source.scene(index, timings=timings)
        t = time.perf_counter()
        result = edit_scene(scene, rng, self.edit, edits=[] if self.edit is None else None)
        t = time.perf_counter()
        if timings is not None:
            et = result.timings
            edit_ms = sum(v for k, v in et.items() if k not in ("render", "human", "labels"))
            timings["render"] = timings.get("render", 0.0) + et.get("render", 0.0)
            timings["edit"] = timings.get("edit", 0.0) + edit_ms
            timings["people"] = timings.get("people", 0.0) + et.get("human", 0.0)
            timings["labels"] = timings.get("labels", 0.0) + et.get("labels", 0.0)
        instances = []
        position: dict[int, int] = {}  # car index in the scene -> position in ``instances``
        for lab in result.labels:
            if lab.ignore or lab.area == 0:
                continue
            position[lab.car_index] = len(instances)
            x, y, w, h = lab.bbox  # the mask's box (augment.edit.labels), not recomputed from the mask
            instances.append(
                Instance(
                    category_id=int(lab.category),
                    mask=lab.mask,
                    box=np.array([x, y, x + w, y + h], dtype=np.float32),
                    part_mask=lab.part_mask if lab.part_mask is not None and lab.part_mask.any() else None,
                    states=np.asarray(lab.states, dtype=np.uint8),
                    extra={
                        "car_id": int(lab.car_id),
                        "pose": [float(v) for v in np.asarray(lab.pose).reshape(-1)] if lab.pose is not None else None,
                    },
                )
            )
        # VHI people (EditConfig.p_human): category person with COCO keypoints and the interaction,
        # naming its car by position in the sample (write_vus_coco turns it into an annotation id);
        # bystanders (EditConfig.p_bystander) have no interaction record. keep_categories drops people
        # from the detection targets unless asked for.
        for person in result.people:
            if person.area == 0 or not (person.bystander or person.car_index in position):
                continue  # nothing seen of it, or of the car it interacts with
            extra = {}
            if not person.bystander:
                extra["interaction"] = {
                    "vehicle_index": position[person.car_index],
                    "part": person.part,
                    "label": person.label,
                }
            instances.append(
                Instance(category_id=CATEGORY_PERSON, mask=person.mask, keypoints=person.keypoints, extra=extra)
            )
        sample = Sample(
            image=result.image,
            instances=instances,
            image_id=int(index),
            file_name=str(scene.image_id),
            ignore=scene.ignore_mask,
            meta={"K": scene.K, "epoch": int(epoch), "edit_stats": dict(result.stats)},
        )
        t = _tock(timings, "labels", t)
        if self.transform is not None:
            sample = self.transform(sample, rng)
        _tock(timings, "transform", t)
        return sample

    def __getitem__(self, key):
        """``(image, target)`` of ``(epoch, index)``; ``target["sample_stats"]`` counts the samples skipped on
        the way (``skipped/<reason>``) and the sampler's edit counts (``edit/<reason>``), which the
        LightningModule sums into per-epoch metrics (DataLoader workers hold their own copies of the
        dataset, so counters kept here would never reach the training process)."""
        epoch, index = key if isinstance(key, tuple) else (self.int_epoch, key)
        n = len(self)
        skipped: Counter[str] = Counter()
        for attempt in range(self.max_retries + 1):
            i = (int(index) + attempt) % n
            try:
                sample = self.sample(epoch, i)
            except SAMPLE_ERRORS as e:
                reason = type(e).__name__
                skipped[reason] += 1
                self.skipped[reason] += 1
                where = self.source.describe(i) if hasattr(self.source, "describe") else f"index {i}"
                log.warning("skipping sample %d (epoch %d, %s): %s: %s", i, epoch, where, reason, e)
                continue
            stats = sample.meta.get("edit_stats", {})
            self.edit_stats.update(stats)
            image, target = to_tensors(sample, keep_categories=self.keep_categories, packed=self.packed)
            target["sample_stats"] = {
                **{f"skipped/{k}": int(v) for k, v in skipped.items()},
                **{f"edit/{k}": int(v) for k, v in stats.items()},
            }
            return image, target
        raise RuntimeError(
            f"{self.max_retries + 1} consecutive samples from index {index} failed; "
            f"skipped so far: {dict(self.skipped)}"
        )


class EpochIndexSampler(torch.utils.data.Sampler):
    """Yields ``(epoch, index)`` so a dataset can seed each sample by its epoch without worker state.

    Shuffles with a generator seeded by ``(seed, epoch)``; shards across ``num_replicas`` ranks (DDP) by
    striding, padding to equal length. Lightning calls :meth:`set_epoch` at every epoch start. ``skip``
    drops that many of the rank's first indices from the next iteration only (a fit resumed mid-epoch, see
    :class:`datamodules.datamodule.ResumableLoader`); the length stays the epoch's.
    """

    def __init__(
        self, length: int, shuffle: bool = True, seed: int = 0, num_replicas: int | None = None, rank: int | None = None
    ):
        self.length = int(length)
        self.shuffle = shuffle
        self.seed = int(seed)
        if num_replicas is None:
            dist = torch.distributed
            num_replicas = dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1
            rank = dist.get_rank() if dist.is_available() and dist.is_initialized() else 0
        self.num_replicas = int(num_replicas)
        self.rank = int(rank or 0)
        self.epoch = 0
        self.skip = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def indices(self) -> list[int]:
        if self.shuffle:
            g = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, 7919]))
            order = g.permutation(self.length).tolist()
        else:
            order = list(range(self.length))
        per_rank = -(-self.length // self.num_replicas)
        order += order[: per_rank * self.num_replicas - len(order)]
        return order[self.rank :: self.num_replicas]

    def __iter__(self):
        skip, self.skip = self.skip, 0
        return iter([(self.epoch, i) for i in self.indices()[skip:]])

    def __len__(self) -> int:
        return -(-self.length // self.num_replicas)


class RepeatedEpochSampler(torch.utils.data.SequentialSampler):
    """``(epoch, index)`` keys of one fixed epoch in index order, whatever epoch :meth:`set_epoch` is given:
    every epoch trains on the same samples, the same edits included.

    For ``trainer.overfit_batches`` (``debug=overfit``): the losses of a few batches must go towards zero,
    which edits drawn anew each epoch would prevent. A ``SequentialSampler`` because Lightning swaps any
    other training sampler for one over plain indices when it overfits. ``skip`` as for
    :class:`EpochIndexSampler`.
    """

    def __init__(self, length: int, epoch: int = 0):
        super().__init__(range(int(length)))
        self.epoch = int(epoch)
        self.skip = 0

    def set_epoch(self, epoch: int) -> None:
        """Kept for the loaders that call it; the samples stay those of :attr:`epoch`."""

    def __iter__(self):
        skip, self.skip = self.skip, 0
        return iter([(self.epoch, i) for i in range(skip, len(self))])


class LabelledDataset(torch.utils.data.Dataset):
    """Tensors of a dataset of ready-made labelled :class:`Sample` objects (VUS COCO, COCO, Cityscapes...).

    Args:
        dataset: indexable of :class:`Sample`.
        size: ``(width, height)`` to resize to, or None.
        flip_prob: horizontal flip probability (training only; states swap left/right).
        seed: seed of the flips, drawn per ``(seed, epoch, index)`` like :class:`AugmentedDataset`.
        category_map: ``{dataset category id: label}`` applied before filtering (e.g. COCO's 80 classes to
            1..80 for the auxiliary pre-training); None keeps the ids.
        keep_categories: labels kept in the targets; None keeps all.
    """

    def __init__(
        self,
        dataset,
        size: tuple[int, int] | list[int] | None = None,
        flip_prob: float = 0.0,
        seed: int = 0,
        category_map: dict | None = None,
        keep_categories=(CATEGORY_CAR, CATEGORY_CAR_UNCOMMON),
    ):
        self.dataset = dataset
        self.transform = TrainTransform(size=size, flip_prob=flip_prob)
        self.seed = int(seed)
        self.category_map = None if category_map is None else {int(k): int(v) for k, v in category_map.items()}
        self.keep_categories = None if keep_categories is None else tuple(keep_categories)
        #: Targets with packed masks (``to_tensors(packed=True)``): set by the DataModule for a fit's workers.
        self.packed = False

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key):
        epoch, index = key if isinstance(key, tuple) else (0, key)
        sample = self.dataset[index]
        if self.category_map is not None:
            for inst in sample.instances:
                inst.category_id = self.category_map.get(inst.category_id, -1)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, int(epoch), int(index)]))
        skipped = sample.meta.get("skipped") if isinstance(sample.meta, dict) else None
        image, target = to_tensors(
            self.transform(sample, rng), keep_categories=self.keep_categories, packed=self.packed
        )
        if skipped:  # images the dataset skipped on the way (summed per epoch by the LightningModule)
            target["sample_stats"] = {f"skipped/{k}": int(v) for k, v in skipped.items()}
        return image, target


#: Validation/test wrapper: no flips.
EvalDataset = LabelledDataset


def synthetic_world(settings: dict, cache_root: str | Path | None = None) -> Path:
    """Build (once, cached by its settings) the built-in synthetic world and return its root."""
    from datamodules.synthetic import ensure_world

    kwargs = {} if cache_root is None else {"cache_root": Path(cache_root)}
    return Path(ensure_world(dict(settings), **kwargs))


class SyntheticSceneSource(ApolloSceneSource):
    """:class:`ApolloSceneSource` over the built-in synthetic world, built on first use into the cache."""

    def __init__(
        self,
        world: dict,
        split: str = "train",
        size=None,
        max_images: int | None = None,
        cache_root: str | Path | None = None,
    ):
        root = synthetic_world(world, cache_root)
        super().__init__(root, split=split, parts_dir=root / "parts", size=size, max_images=max_images)


def synthetic_test_set(
    world: dict, size=None, cache_root: str | Path | None = None, keep_categories=(CATEGORY_CAR, CATEGORY_CAR_UNCOMMON)
):
    """The synthetic world's VUS-format test split (3D-rendered uncommon states) as an :class:`EvalDataset`
    (``keep_categories`` with person: its people, keypoints and interactions too, for VHI evaluation)."""
    from datamodules.vus_coco import VUSCocoDataset

    root = synthetic_world(world, cache_root)
    return EvalDataset(VUSCocoDataset(root / "vus_test.json", strict=True), size=size, keep_categories=keep_categories)


def vus_coco_set(
    ann_file: str | Path,
    image_root: str | Path | None = None,
    size=None,
    keep_categories=(CATEGORY_CAR, CATEGORY_CAR_UNCOMMON),
):
    """A VUS-format (or authors' release format) COCO file as an :class:`EvalDataset`; ground truth is
    checked in full when it loads (``strict``): a malformed file is refused before any metric runs."""
    from datamodules.vus_coco import VUSCocoDataset

    return EvalDataset(VUSCocoDataset(ann_file, image_root, strict=True), size=size, keep_categories=keep_categories)


def coco_set(
    ann_file: str | Path,
    image_root: str | Path | None = None,
    size=None,
    flip_prob: float = 0.0,
    seed: int = 0,
    contiguous: bool = True,
):
    """A general COCO instance-segmentation file (the auxiliary backbone's pre-training); categories are
    mapped to 1..C in id order when ``contiguous``."""
    from datamodules.vus_coco import VUSCocoDataset

    ds = VUSCocoDataset(ann_file, image_root)
    ids = sorted(int(c["id"]) for c in ds.categories)
    cmap = {cid: i + 1 for i, cid in enumerate(ids)} if contiguous else None
    return LabelledDataset(ds, size=size, flip_prob=flip_prob, seed=seed, category_map=cmap, keep_categories=None)


def instance_png_set(
    kind: str,
    root: str | Path,
    split: str,
    size=None,
    flip_prob: float = 0.0,
    seed: int = 0,
    holdout: str | None = None,
    holdout_fraction: float = 0.2,
):
    """Cityscapes (``kind=cityscapes``) or KITTI (``kind=kitti``) car instances as a :class:`LabelledDataset`.

    ``holdout`` = ``train`` | ``val`` splits a folder that has no separate validation set (KITTI's labelled
    ``training``) by index: the last ``holdout_fraction`` of the images is the validation part.
    """
    from datamodules.instance_png import CityscapesCars, KittiInstanceCars

    ds = CityscapesCars(root, split) if kind == "cityscapes" else KittiInstanceCars(root, split)
    if holdout is not None:
        cut = int(round(len(ds) * (1.0 - holdout_fraction)))
        ds.images = ds.images[:cut] if holdout == "train" else ds.images[cut:]
    return LabelledDataset(ds, size=size, flip_prob=flip_prob, seed=seed)
