"""Preview sheet of a built world: test images with their labels drawn (instance outline and box, part
mask, state text), so a person can see what the world looks like and that labels sit on the pixels."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from augment.vocab import STATE_ITEMS
from datamodules.apollocar3d import read_image
from datamodules.vus_coco import decode_segmentation

_SHORT = {
    "bonnet_lifted": "bonnet",
    "trunk_lifted": "trunk",
    "door_fl_open": "FL",
    "door_fr_open": "FR",
    "door_bl_open": "BL",
    "door_br_open": "BR",
    "headlight_left_turn": "turnHL",
    "headlight_right_turn": "turnHR",
    "taillight_left_turn": "turnTL",
    "taillight_right_turn": "turnTR",
    "taillight_stop": "stop",
    "alarm": "alarm",
}


def state_text(states) -> str:
    items = [_SHORT[n] for n, v in zip(STATE_ITEMS, states, strict=True) if v]
    return ",".join(items) if items else "common"


def draw_labels(image: np.ndarray, anns: list[dict]) -> np.ndarray:
    """(H, W, 3) uint8 RGB with each annotation's outline, box, part mask (magenta) and state text."""
    H, W = image.shape[:2]
    out = image.copy()
    palette = [(255, 200, 0), (0, 220, 255), (120, 255, 80), (255, 120, 40), (200, 120, 255), (255, 255, 255)]
    for k, a in enumerate(anns):
        col = palette[k % len(palette)]
        m = decode_segmentation(a["segmentation"], H, W, "preview")
        pm = decode_segmentation(a.get("segmentation_part"), H, W, "preview")
        if pm.any():
            out[pm] = (0.45 * out[pm] + 0.55 * np.array([255, 0, 255])).astype(np.uint8)
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, col, 1)
        x, y, w, h = (int(round(v)) for v in a["bbox"])
        if a["category_id"] == 2:
            cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), col, 1)
            text = state_text(a["states"])
            cv2.putText(out, text, (x, max(10, y - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(out, text, (x, max(10, y - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.38, col, 1, cv2.LINE_AA)
    return out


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
    cv2.imwrite(str(out_path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return out_path
