"""Same seed, same augmented samples, whatever the number of DataLoader workers; new edits every epoch."""

from __future__ import annotations

import functools

import pytest
import torch

from datamodules.augmented import AugmentedDataset, SyntheticSceneSource
from datamodules.datamodule import VUSDataModule
from datamodules.transforms import TrainTransform

WORLD = dict(num_images=6, num_test_images=0, seed=11, resolution=[320, 256], num_models=3, workers=1)
EDIT = dict(p_edit=1.0, min_area=200, min_part_pixels=10, p_lights=0.5)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("synth")


def _datamodule(cache, workers: int = 0, seed: int = 0) -> VUSDataModule:
    train = functools.partial(
        AugmentedDataset,
        source=SyntheticSceneSource(WORLD, cache_root=cache),
        edit=EDIT,
        seed=seed,
        transform=TrainTransform(size=(160, 128), flip_prob=0.5),
    )
    dm = VUSDataModule(train=train, batch_size=2, num_workers=workers, seed=seed)
    dm.setup("fit")
    return dm


def _batches(cache, workers: int, seed: int = 0, epoch: int = 0) -> list:
    loader = _datamodule(cache, workers, seed).train_dataloader()
    loader.sampler.set_epoch(epoch)
    return list(loader)


def _same(a, b) -> bool:
    for (ia, ta), (ib, tb) in zip(a, b, strict=True):
        for x, y in zip(ia, ib, strict=True):
            if not torch.equal(x, y):
                return False
        for x, y in zip(ta, tb, strict=True):
            for k in ("boxes", "labels", "masks", "part_masks", "states"):
                if not torch.equal(x[k], y[k]):
                    return False
    return len(a) == len(b)


@pytest.mark.timeout(300)  # a worker that hangs on OpenCV's thread pool must fail, not stall the suite
def test_same_seed_same_samples_whatever_the_workers(cache):
    import cv2
    import numpy as np

    # Start OpenCV's thread pool in this process first: forked workers must not hang on it.
    cv2.setNumThreads(2)
    cv2.GaussianBlur(np.zeros((1500, 1500, 3), np.float32), (7, 7), 1.5)
    ref = _batches(cache, workers=0)
    assert any((t["labels"] == 2).any() for _, ts in ref for t in ts), "no edited car: the check would be empty"
    assert _same(ref, _batches(cache, workers=2))
    assert not _same(ref, _batches(cache, workers=0, seed=1))
    assert not _same(ref, _batches(cache, workers=0, epoch=1))


def test_a_broken_image_is_skipped_counted_and_named(cache, tmp_path, caplog):
    import logging
    import shutil

    from datamodules.augmented import ApolloSceneSource, synthetic_world

    root = tmp_path / "world"
    shutil.copytree(synthetic_world(WORLD, cache), root)
    src = ApolloSceneSource(root, split="train")
    broken = src.tree[1].image_path
    broken.write_bytes(b"not a jpeg")
    # One model's part annotation is unreadable: its cars stay labelled, never edited, logged once.
    bad_parts = sorted((root / "parts").glob("*.json"))[0]
    bad_parts.write_text("{not json")
    ds = AugmentedDataset(source=src, edit=EDIT, seed=0)
    with caplog.at_level(logging.WARNING):
        _, t0 = ds[(0, 0)]
        image, t1 = ds[(0, 1)]
        ds[(0, 2)]
    assert t0["sample_stats"].get("skipped/ApolloDataError", 0) == 0
    reason = next(k for k in t1["sample_stats"] if k.startswith("skipped/"))
    assert t1["sample_stats"][reason] == 1  # index 1 was skipped, index 2 served in its place
    assert any(str(broken) in r.getMessage() for r in caplog.records)
    assert sum(str(bad_parts) in r.getMessage() for r in caplog.records) == 1
    assert "edit/edited" in t0["sample_stats"] and image.shape[0] == 3


def test_overfitting_repeats_the_same_samples_every_epoch(cache):
    """trainer.overfit_batches (debug=overfit): every epoch trains on epoch 0's first samples, in order, the
    edits included, through a sampler Lightning keeps; the loader's resume state still works."""
    from types import SimpleNamespace

    from datamodules.augmented import RepeatedEpochSampler

    dm = _datamodule(cache)
    epochs = []
    for epoch in (0, 3):
        dm.trainer = SimpleNamespace(overfit_batches=3, current_epoch=epoch)
        loader = dm.train_dataloader()
        assert isinstance(loader.sampler, torch.utils.data.SequentialSampler)
        loader.sampler.set_epoch(epoch + 1)  # what Lightning calls at an epoch's start
        epochs.append(list(loader))
    assert _same(epochs[0], epochs[1])
    ds = dm.dataset("train")
    assert all(torch.equal(images[0], ds[(0, 2 * b)][0]) for b, (images, _) in enumerate(epochs[0]))
    assert any((t["labels"] == 2).any() for _, ts in epochs[0] for t in ts), "no edited car: the check would be empty"
    # Without overfitting, epochs draw new edits (the loader's usual sampler).
    dm.trainer = None
    assert not isinstance(dm.train_dataloader().sampler, RepeatedEpochSampler)
    # The resume state: one batch done -> a resumed loader starts at the second.
    dm.trainer = SimpleNamespace(overfit_batches=3, current_epoch=0)
    loader = dm.train_dataloader()
    loader.progress = lambda: (1, len(loader))
    state = loader.state_dict()
    assert state == {"epoch": 0, "batches_done": 1, "complete": False}
    resumed = dm.train_dataloader()
    resumed.load_state_dict(state)
    assert _same(list(resumed), epochs[0][1:])


def test_a_plain_index_reads_the_draw_of_int_epoch(cache):
    """vusnet-eval split=train_edits reads the training set by plain indices with ``int_epoch`` set: sample i
    is then the one the sampler's (int_epoch, i) key gives, with that epoch's edits."""
    ds = _datamodule(cache).dataset("train")
    assert ds.int_epoch == 0
    i = next(i for i in range(len(ds)) if (ds[(5, i)][1]["labels"] == 2).any())  # an image with an edit
    assert torch.equal(ds[i][0], ds[(0, i)][0])
    ds.int_epoch = 5
    image, target = ds[i]
    assert torch.equal(image, ds[(5, i)][0]) and torch.equal(target["labels"], ds[(5, i)][1]["labels"])
    assert not torch.equal(image, ds[(0, i)][0])
