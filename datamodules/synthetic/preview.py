"""Preview sheet of a built world: test images with their labels drawn (``augment.overlay``: instance
mask and box, part mask, state text), so a person can see what the world looks like and that labels sit on
the pixels."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from augment.io import write_image
from augment.overlay import draw_instances, xywh_to_xyxy
from augment.vocab import NUM_STATES
from datamodules.apollocar3d import read_image
from datamodules.vus_coco import decode_segmentation


def draw_labels(image: np.ndarray, anns: list[dict]) -> np.ndarray:
    """(H, W, 3) uint8 RGB with each VUS-format annotation drawn by :func:`augment.overlay.draw_instances`
    (mask, box, part mask and state text of uncommon cars; people with their keypoints)."""
    H, W = image.shape[:2]
    if not anns:
        return image.copy()
    return draw_instances(
        image,
        xywh_to_xyxy([a["bbox"] for a in anns]),
        [a["category_id"] for a in anns],
        masks=[decode_segmentation(a["segmentation"], H, W, "preview") for a in anns],
        part_masks=[decode_segmentation(a.get("segmentation_part"), H, W, "preview") for a in anns],
        states=np.array([a.get("states") or [0] * NUM_STATES for a in anns], np.float32),
        keypoints=[a.get("keypoints") for a in anns],
        captions=[(a.get("interaction") or {}).get("label", "") for a in anns],
    )


def preview_sheet(
    world_dir: str | Path, out_path: str | Path, num: int = 6, columns: int = 2, tile_width: int = 846
) -> Path:
    """Write a PNG sheet of the first ``num`` test images with labels drawn; returns its path."""
    world = Path(world_dir)
    doc = json.loads((world / "vus_test.json").read_text())
    by_image: dict[int, list[dict]] = {}
    for a in doc["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    # prefer images that show uncommon states
    images = sorted(
        doc["images"], key=lambda im: (-sum(a["category_id"] == 2 for a in by_image.get(im["id"], [])), im["id"])
    )[:num]
    images.sort(key=lambda im: im["id"])
    tiles = []
    for im in images:
        img = draw_labels(read_image(world / im["file_name"]), by_image.get(im["id"], []))
        scale = tile_width / img.shape[1]
        tiles.append(cv2.resize(img, (tile_width, int(round(img.shape[0] * scale))), interpolation=cv2.INTER_AREA))
    if not tiles:
        raise ValueError(f"{world / 'vus_test.json'}: no test images to preview")
    th = max(t.shape[0] for t in tiles)
    blank = np.zeros((th, tile_width, 3), np.uint8)
    rows = []
    for r in range(0, len(tiles), columns):
        row = tiles[r : r + columns] + [blank] * (columns - len(tiles[r : r + columns]))
        rows.append(np.concatenate([np.pad(t, ((0, th - t.shape[0]), (0, 0), (0, 0))) for t in row], axis=1))
    sheet = np.concatenate(rows, axis=0)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    write_image(out_path, sheet)
    return out_path
