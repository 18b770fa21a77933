"""``vusnet-eval ckpt_path=... [data=...] [split=test|val]``: evaluate a checkpoint.

Prints the metrics as a table and writes ``metrics.json`` (flat keys such as ``test/bbox_map``,
``test/segm_map``, ``test/part_map``, ``test/state_match``, ``test/bbox_max_iou``, ``test/segm_max_iou``)
into the run folder.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import hydra
from omegaconf import DictConfig

from vusnet.paths import CONF_DIR


def evaluate(cfg: DictConfig) -> dict[str, float]:
    import lightning as L
    from hydra.utils import instantiate

    from vusnet.lit import VUSLitModule

    ckpt = Path(cfg.ckpt_path)
    if not ckpt.is_file():
        raise FileNotFoundError(f"ckpt_path={ckpt}: no such checkpoint")
    L.seed_everything(cfg.seed, workers=True)
    model = VUSLitModule.load_from_checkpoint(str(ckpt), map_location="cpu")
    datamodule = instantiate(cfg.data)
    trainer = instantiate(cfg.trainer)
    if cfg.split == "val":
        trainer.validate(model, datamodule=datamodule)
        metrics = model.val_metrics
    else:
        trainer.test(model, datamodule=datamodule)
        metrics = model.test_metrics
    out = Path(cfg.paths.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    clean = {k: (v if isinstance(v, float) and math.isfinite(v) else None) for k, v in metrics.items()}
    (out / "metrics.json").write_text(json.dumps(clean, indent=2, sort_keys=True))
    width = max((len(k) for k in clean), default=10)
    print(f"\n{'metric':{width}s} | value")
    print("-" * width + "-+-------")
    for k in sorted(clean):
        print(f"{k:{width}s} | {'missing' if clean[k] is None else f'{clean[k]:.4f}'}")
    print(f"\nwrote {out / 'metrics.json'}")
    return clean


@hydra.main(config_path=str(CONF_DIR), config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    evaluate(cfg)


if __name__ == "__main__":
    main()
