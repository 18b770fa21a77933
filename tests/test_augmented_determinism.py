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


def _batches(cache, workers: int, seed: int = 0, epoch: int = 0) -> list:
    train = functools.partial(AugmentedDataset, source=SyntheticSceneSource(WORLD, cache_root=cache), edit=EDIT,
                              seed=seed, transform=TrainTransform(size=(160, 128), flip_prob=0.5))
    dm = VUSDataModule(train=train, batch_size=2, num_workers=workers, seed=seed)
    dm.setup("fit")
    loader = dm.train_dataloader()
    loader.sampler.set_epoch(epoch)
    return list(loader)


def _same(a, b) -> bool:
    for (ia, ta), (ib, tb) in zip(a, b):
        for x, y in zip(ia, ib):
            if not torch.equal(x, y):
                return False
        for x, y in zip(ta, tb):
            for k in ("boxes", "labels", "masks", "part_masks", "states"):
                if not torch.equal(x[k], y[k]):
                    return False
    return len(a) == len(b)


def test_same_seed_same_samples_whatever_the_workers(cache):
    ref = _batches(cache, workers=0)
    assert any((t["labels"] == 2).any() for _, ts in ref for t in ts), "no edited car: the check would be empty"
    assert _same(ref, _batches(cache, workers=2))
    assert not _same(ref, _batches(cache, workers=0, seed=1))
    assert not _same(ref, _batches(cache, workers=0, epoch=1))
