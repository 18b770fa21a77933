"""A deterministic toy batch in the DataModule's contract, for tests and the train-step benchmark."""

from __future__ import annotations

import torch


def toy_batch(n_images: int = 2, height: int = 96, width: int = 128, seed: int = 0):
    """``(images, targets)``: ``n_images`` random images (3, H, W) in [0, 1] with three instances each.

    Instances (boxes scaled to the image): a car (label 1), an uncommon car (label 2) whose part mask is
    its left half, and a person (label 3, ignored by the network). GT j has state item j set, so a
    mismatch between RoIs and their GT shows in the state targets.
    """
    g = torch.Generator().manual_seed(seed)
    sx, sy = width / 128, height / 96
    boxes = torch.tensor([[8.0, 10.0, 60.0, 70.0], [64.0, 20.0, 120.0, 88.0], [2.0, 2.0, 30.0, 30.0]])
    boxes = (boxes * torch.tensor([sx, sy, sx, sy])).round()
    images, targets = [], []
    for i in range(n_images):
        images.append(torch.rand(3, height, width, generator=g))
        masks = torch.zeros(3, height, width, dtype=torch.uint8)
        for j, b in enumerate(boxes.long().tolist()):
            masks[j, b[1] : b[3], b[0] : b[2]] = 1
        parts = torch.zeros_like(masks)
        x0, y0, x1, y1 = boxes[1].long().tolist()
        parts[1, y0:y1, x0 : (x0 + x1) // 2] = 1
        states = torch.eye(3, 12)
        targets.append(
            {
                "boxes": boxes.clone(),
                "labels": torch.tensor([1, 2, 3]),
                "masks": masks,
                "part_masks": parts,
                "states": states,
                "image_id": i,
            }
        )
    return images, targets
