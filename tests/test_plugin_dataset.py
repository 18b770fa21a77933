"""The README's recipe for a new dataset: one class returning Samples and one data config."""

from __future__ import annotations

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from datamodules.sample import Instance, Sample


class SquareCars:
    """A dataset in the contract: ``Sample`` per index (RGB uint8 image, instances with masks and states)."""

    def __init__(self, n: int, split: str):
        self.n, self.split = n, split

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> Sample:
        image = np.full((60, 80, 3), 40 * i, np.uint8)
        mask = np.zeros((60, 80), bool)
        mask[10:30, 5 + i : 45 + i] = True
        part = np.zeros_like(mask)
        part[10:30, 5 + i : 15 + i] = True
        states = np.zeros(12, np.uint8)
        states[2] = 1  # door_fl_open
        return Sample(image, [Instance(2, mask, part_mask=part, states=states)], image_id=i)


DATA_YAML = """
_target_: datamodules.datamodule.VUSDataModule
batch_size: 2
image_size: [40, 30]
train:
  _target_: datamodules.augmented.LabelledDataset
  _partial_: true
  dataset: {_target_: tests.test_plugin_dataset.SquareCars, n: 3, split: train}
  size: ${image_size}
  flip_prob: 1.0
val:
  _target_: datamodules.augmented.LabelledDataset
  _partial_: true
  dataset: {_target_: tests.test_plugin_dataset.SquareCars, n: 2, split: val}
  size: ${image_size}
"""


def test_one_class_and_one_config_make_a_datamodule():
    dm = instantiate(OmegaConf.create(DATA_YAML))
    dm.setup("fit")
    images, targets = next(iter(dm.train_dataloader()))
    assert len(images) == 2 and images[0].shape == (3, 30, 40) and images[0].dtype == torch.uint8
    t = targets[0]
    assert t["labels"].tolist() == [2] and t["masks"].shape == (1, 30, 40) and t["part_masks"].shape == (1, 30, 40)
    # flip_prob=1: the door moves from front-left to front-right, the part from the left to the right side.
    assert t["states"][0, 2] == 0 and t["states"][0, 3] == 1
    cols = torch.nonzero(t["part_masks"][0]).float()[:, 1]
    assert cols.mean() > torch.nonzero(t["masks"][0]).float()[:, 1].mean()
    val_images, val_targets = next(iter(dm.val_dataloader()))
    assert len(val_images) == 2 and val_targets[1]["states"][0, 2] == 1  # no flips in validation
