"""``vusnet-eval ckpt_path=... [data=...] [split=test|val]``: evaluate a checkpoint.

Prints the metrics as a table and writes ``metrics.json`` (flat keys such as ``test/bbox_map``,
``test/segm_map``, ``test/part_map``, ``test/state_match``, ``test/bbox_max_iou``, ``test/segm_max_iou``)
into the run folder.
"""

from __future__ import annotations

import math
from pathlib import Path

import hydra
from omegaconf import DictConfig

from vusnet.paths import CONF_DIR


def evaluate(cfg: DictConfig) -> dict[str, float]:
    import lightning as L
    from hydra.utils import instantiate

    from augment.io import write_json
    from vusnet.checkpoints import load_module
    from vusnet.config_checks import EVAL_CHECKS, check_config
    from vusnet.lit import VUSLitModule

    check_config(cfg, EVAL_CHECKS)
    ckpt = Path(cfg.ckpt_path)
    L.seed_everything(cfg.seed, workers=True)
    model = load_module(VUSLitModule, ckpt, map_location="cpu")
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
    write_json(out / "metrics.json", clean, indent=2, sort_keys=True)
    width = max((len(k) for k in clean), default=10)
    print(f"\n{'metric':{width}s} | value")
    print("-" * width + "-+-------")
    for k in sorted(clean):
        print(f"{k:{width}s} | {'missing' if clean[k] is None else f'{clean[k]:.4f}'}")
    print(f"\nwrote {out / 'metrics.json'}")
    return clean


@hydra.main(config_path=str(CONF_DIR), config_name="eval", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    evaluate(cfg)


def main() -> None:
    from vusnet.signals import handled

    with handled():
        _hydra_main()


if __name__ == "__main__":
    main()
