"""``vusnet-predict ckpt_path=... input=FILE|DIR output=DIR``: run a checkpoint on images.

Writes ``<name>.png`` overlays (common cars green, uncommon red with the dynamic-part mask in blue and
the state text, as in the paper's Fig. 1) and ``<name>.json`` with boxes, labels, scores, states (the
12 items by name with probabilities) and RLE masks and part masks.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import hydra
import numpy as np
from omegaconf import DictConfig

from augment.vocab import CATEGORIES, STATE_ITEMS
from vusnet.paths import CONF_DIR

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def list_images(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        if files:
            return files
        raise SystemExit(f"input={path}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
    raise SystemExit(f"input={path}: no such file or folder")


def prediction_json(pred: dict, score_thresh: float) -> list[dict]:
    from datamodules.vus_coco import encode_mask

    names = {c["id"]: c["name"] for c in CATEGORIES}
    out = []
    for i in range(len(pred["boxes"])):
        score = float(pred["scores"][i])
        if score < score_thresh:
            continue
        d = {
            "box_xyxy": [round(float(v), 2) for v in pred["boxes"][i]],
            "label": int(pred["labels"][i]),
            "category": names.get(int(pred["labels"][i]), str(int(pred["labels"][i]))),
            "score": round(score, 4),
        }
        if "states" in pred:
            d["states"] = {name: round(float(p), 4) for name, p in zip(STATE_ITEMS, pred["states"][i], strict=True)}
        if "masks" in pred:
            d["mask"] = encode_mask(np.asarray(pred["masks"][i]).reshape(pred["masks"].shape[-2:]) > 0.5)
        if "part_masks" in pred:
            d["part_mask"] = encode_mask(np.asarray(pred["part_masks"][i]).reshape(pred["part_masks"].shape[-2:]) > 0.5)
        out.append(d)
    return out


def predict(cfg: DictConfig) -> list[Path]:
    import torch

    from datamodules.apollocar3d import read_image
    from vusnet.lit import VUSLitModule
    from vusnet.visualize import draw_prediction

    ckpt = Path(cfg.ckpt_path)
    if not ckpt.is_file():
        raise FileNotFoundError(f"ckpt_path={ckpt}: no such checkpoint")
    model = VUSLitModule.load_from_checkpoint(str(ckpt), map_location=cfg.device).eval().to(cfg.device)
    out_dir = Path(cfg.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for path in list_images(Path(cfg.input)):
        image = read_image(path)
        if cfg.image_size:
            image = cv2.resize(image, tuple(int(v) for v in cfg.image_size), interpolation=cv2.INTER_AREA)
        tensor = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0)
        with torch.no_grad():
            pred = {k: v.cpu() for k, v in model([tensor.to(cfg.device)])[0].items()}
        overlay = draw_prediction(tensor, pred, cfg.score_thresh)
        cv2.imwrite(str(out_dir / f"{path.stem}.png"), cv2.cvtColor(overlay, cv2.COLOR_RGB2BGR))
        doc = {
            "image": str(path),
            "width": image.shape[1],
            "height": image.shape[0],
            "instances": prediction_json(pred, cfg.score_thresh),
        }
        (out_dir / f"{path.stem}.json").write_text(json.dumps(doc))
        written.append(out_dir / f"{path.stem}.png")
        print(f"{path.name}: {len(doc['instances'])} instances >= {cfg.score_thresh}")
    print(f"wrote {len(written)} overlays and JSON files to {out_dir}")
    return written


@hydra.main(config_path=str(CONF_DIR), config_name="predict", version_base="1.3")
def main(cfg: DictConfig) -> None:
    predict(cfg)


if __name__ == "__main__":
    main()
