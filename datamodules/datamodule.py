"""The LightningDataModule: plug-in train / val / test datasets chosen by Hydra (``data=<name>``).

Each ``conf/data/<name>.yaml`` names dataset *factories* (``_partial_: true``) for the splits; the module
builds them in :meth:`setup`, so nothing heavy happens at config time. Adding a dataset is one class
(returning ``(image, target)`` pairs, see ``datamodules.sample.to_tensors``) and one YAML file.

Training batches are indexed by ``(epoch, index)`` (:class:`~datamodules.augmented.EpochIndexSampler`),
so an augmented sample depends only on ``(seed, epoch, index)``, not on the worker that makes it. The
training loader (:class:`ResumableLoader`) stores its place in the epoch in every checkpoint, so a fit
resumed mid-epoch continues the same sample stream instead of starting the epoch again.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import lightning as L
import torch

from datamodules.augmented import EpochIndexSampler, RepeatedEpochSampler
from datamodules.sample import collate, collate_packed, unpack_batch

log = logging.getLogger(__name__)


def _worker_init(worker_id: int) -> None:
    # Each worker is one process editing images: one torch thread each (OpenCV: see WorkerLoader).
    torch.set_num_threads(1)


class WorkerLoader(torch.utils.data.DataLoader):
    """A DataLoader whose worker processes run OpenCV single-threaded.

    OpenCV's thread pool is not fork-safe: ``cv2.setNumThreads`` inside a forked worker hangs when the
    parent had used the pool. So the parent switches OpenCV to one thread while the workers are forked
    (they inherit it) and restores its own setting afterwards.
    """

    def _get_iterator(self):
        if self.num_workers == 0:
            return super()._get_iterator()
        import cv2

        threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            return super()._get_iterator()
        finally:
            cv2.setNumThreads(threads)


class ResumableLoader(WorkerLoader):
    """The training DataLoader over an :class:`EpochIndexSampler`, resumable mid-epoch.

    Lightning saves :meth:`state_dict` in each checkpoint and hands it to :meth:`load_state_dict` when a
    fit resumes, before the first iteration: the sampler then skips the batches the model already trained
    on in that epoch (or moves to the next epoch when that one was complete). ``progress`` is set by the
    DataModule: it returns ``(batches trained on this epoch, batches per epoch)`` from the trainer's loop
    counters (the loader's own count would include Lightning's prefetched batch).
    """

    progress = None

    def state_dict(self) -> dict:
        done, total = self.progress() if self.progress is not None else (0, len(self))
        return {"epoch": int(self.sampler.epoch), "batches_done": int(done), "complete": bool(done >= total)}

    def load_state_dict(self, state: dict) -> None:
        epoch, done = int(state["epoch"]), int(state["batches_done"])
        if state.get("complete"):
            self.sampler.set_epoch(epoch + 1)
            self.sampler.skip = 0
        else:
            self.sampler.set_epoch(epoch)
            self.sampler.skip = done * int(self.batch_size)
        log.info("train loader resumed at epoch %d, batch %d", self.sampler.epoch, 0 if state.get("complete") else done)


#: Target key of a padding sample (``True``): see :class:`ShardSampler`; evaluation does not count it.
EVAL_PADDING = "eval_padding"


class ShardSampler(torch.utils.data.Sampler):
    """Evaluation indices of one rank: ``rank, rank + W, rank + 2W, ...`` of ``range(length)``.

    Over the ``W`` ranks every image comes exactly once, so the metrics merged across ranks
    (``VUSLitModule._gather``) are those of one process evaluating the whole split. A rank with fewer
    images is padded to ``ceil(length / W)`` with indices ``length + j`` (image ``j`` again, marked
    :data:`EVAL_PADDING` by :class:`EvalDataset`): every rank then runs the evaluation loop and its epoch-end
    merge (a rank without batches would skip it and leave the others waiting), and the padding is not
    counted. Without a process group it is the identity order.
    """

    def __init__(self, length: int, num_replicas: int | None = None, rank: int | None = None):
        if num_replicas is None:
            dist = torch.distributed
            initialized = dist.is_available() and dist.is_initialized()
            num_replicas = dist.get_world_size() if initialized else 1
            rank = dist.get_rank() if initialized else 0
        self.length, self.num_replicas, self.rank = int(length), int(num_replicas), int(rank or 0)
        if not 0 <= self.rank < self.num_replicas:
            raise ValueError(f"rank {self.rank} is not in [0, {self.num_replicas})")

    def own(self) -> range:
        """This rank's share of the split."""
        return range(self.rank, self.length, self.num_replicas)

    def __iter__(self):
        own = self.own()
        pad = len(self) - len(own)
        return iter([*own, *(self.length + j % self.length for j in range(pad))])

    def __len__(self) -> int:
        return -(-self.length // self.num_replicas)


class EvalDataset(torch.utils.data.Dataset):
    """An evaluation split read through :class:`ShardSampler`: index ``len + j`` is sample ``j`` with
    ``target[EVAL_PADDING] = True``."""

    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    @property
    def packed(self) -> bool:
        """The wrapped dataset's ``packed`` switch (False when it has none: the collate packs)."""
        return bool(getattr(self.dataset, "packed", False))

    @packed.setter
    def packed(self, value: bool) -> None:
        if hasattr(self.dataset, "packed"):
            self.dataset.packed = value

    def __getitem__(self, index: int):
        n = len(self.dataset)
        if index < n:
            return self.dataset[index]
        item = self.dataset[index - n]
        if not (isinstance(item, tuple | list) and len(item) == 2 and isinstance(item[1], dict)):
            raise TypeError(f"{type(self.dataset).__name__}: expected (image, target dict) samples, got {type(item)}")
        return item[0], {**item[1], EVAL_PADDING: True}


class VUSDataModule(L.LightningDataModule):
    """Train / val / test dataloaders over plug-in datasets.

    Args:
        train, val, test: zero-argument factories (Hydra ``_partial_``) returning datasets; None -> no split.
        batch_size: images per training batch (per device); eval_batch_size likewise for val/test.
        num_workers: DataLoader worker processes (augmentation runs in them).
        seed: shuffling seed (the augmentation seed is the train dataset's own).
        settings: other keys of the data config (kept for reference; the factories already hold them).
    """

    def __init__(
        self,
        train: Callable | None = None,
        val: Callable | None = None,
        test: Callable | None = None,
        batch_size: int = 2,
        eval_batch_size: int = 2,
        num_workers: int = 0,
        seed: int = 0,
        pin_memory: bool = False,
        persistent_workers: bool = False,
        shuffle: bool = True,
        **settings,
    ):
        super().__init__()
        # Free-form dataset settings the split factories refer to by interpolation (world, image_size...).
        self.settings = settings
        self.factories = {"train": train, "val": val, "test": test}
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self.num_workers = num_workers
        self.seed = seed
        self.pin_memory = pin_memory
        self.persistent_workers = persistent_workers and num_workers > 0
        self.shuffle = shuffle
        self.datasets: dict[str, torch.utils.data.Dataset] = {}

    def dataset(self, split: str):
        """Build (once) and return the dataset of a split; None when the split is not configured."""
        if split not in self.datasets:
            factory = self.factories.get(split)
            if factory is None:
                return None
            self.datasets[split] = factory()
            log.info(
                "%s dataset: %d samples (%s)", split, len(self.datasets[split]), type(self.datasets[split]).__name__
            )
        return self.datasets[split]

    def setup(self, stage: str | None = None) -> None:
        splits = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for split in splits.get(stage, ("train", "val", "test")):
            self.dataset(split)

    def _loader(self, dataset, batch_size: int, sampler=None, cls=WorkerLoader, generator=None):
        collate_fn = self._collate()
        if hasattr(dataset, "packed"):  # the project's datasets cut the packed masks themselves
            dataset.packed = collate_fn is collate_packed
        return cls(
            dataset,
            batch_size=batch_size,
            sampler=sampler,
            shuffle=False,
            num_workers=self.num_workers,
            collate_fn=collate_fn,
            pin_memory=self.pin_memory,
            persistent_workers=self.persistent_workers,
            worker_init_fn=_worker_init if self.num_workers > 0 else None,
            generator=generator,
        )

    def _collate(self):
        """Workers of a fit hand on packed masks (``datamodules.sample.pack_masks``), which
        :meth:`on_after_batch_transfer` unpacks on the device; a loader used outside a Trainer, or without
        workers, yields full masks. A dataset with a ``packed`` attribute (:class:`AugmentedDataset`,
        :class:`LabelledDataset`) is told to pack its targets itself, without full-frame masks; the collate
        packs what still has them (another dataset's targets)."""
        return collate_packed if self.trainer is not None and self.num_workers > 0 else collate

    def on_after_batch_transfer(self, batch, dataloader_idx: int):
        return unpack_batch(batch)

    def _train_progress(self) -> tuple[int, float]:
        loop = self.trainer.fit_loop
        return loop.epoch_loop.batch_progress.current.processed, self.trainer.num_training_batches

    def train_dataloader(self):
        ds = self.dataset("train")
        if ds is None:
            raise RuntimeError("data: no train dataset configured")
        sampler: EpochIndexSampler | RepeatedEpochSampler
        if self.trainer is not None and self.trainer.overfit_batches > 0:
            sampler = RepeatedEpochSampler(len(ds))  # the same few batches, the same edits, every epoch
        else:
            sampler = EpochIndexSampler(len(ds), shuffle=self.shuffle, seed=self.seed)
        if self.trainer is not None:
            sampler.set_epoch(self.trainer.current_epoch)
        # Its own generator: making an iterator draws the workers' base seed from it, not from the global
        # torch RNG, which then depends only on training steps (and is restored exactly on resume).
        loader = self._loader(
            ds, self.batch_size, sampler, cls=ResumableLoader, generator=torch.Generator().manual_seed(self.seed)
        )
        if self.trainer is not None:
            loader.progress = self._train_progress
        return loader

    def val_dataloader(self):
        ds = self.dataset("val")
        return [] if ds is None else self._loader(EvalDataset(ds), self.eval_batch_size, ShardSampler(len(ds)))

    def test_dataloader(self):
        ds = self.dataset("test")
        if ds is None:
            raise RuntimeError("data: no test dataset configured")
        # Under DDP each rank evaluates its own share once (ShardSampler); the evaluators are merged.
        return self._loader(EvalDataset(ds), self.eval_batch_size, ShardSampler(len(ds)))
