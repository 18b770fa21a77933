"""``vusnet-eval ckpt_path=... [data=...] [split=test|val]``: evaluate a checkpoint.

Prints the metrics as a table and writes ``metrics.json`` (flat keys such as ``test/bbox_map``,
``test/segm_map``, ``test/part_map``, ``test/state_match``, ``test/bbox_max_iou``, ``test/segm_max_iou``)
into the run folder. A VHI checkpoint (``model=vhi``; evaluate it with ``data=synthetic_vhi`` or a VUS
COCO file with people) adds ``test/vhi_det_map``, ``test/vhi_desc_match``, ``test/vhi_desc_map``, their
``test/vhi_gt_*`` values on GT boxes, ``test/person_bbox_map``, ``test/kp_map``, and writes
``vhi_predictions.json`` beside ``metrics.json``: a list of ``{image_id, person_box, vehicle_box,
interaction, part, score, ...}`` (boxes ``[x0, y0, x1, y1]`` pixels of the evaluated image).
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
    from vusnet.lit import lit_class_of

    check_config(cfg, EVAL_CHECKS)
    ckpt = Path(cfg.ckpt_path)
    L.seed_everything(cfg.seed, workers=True)
    model = load_module(lit_class_of(ckpt), ckpt, map_location="cpu")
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
    vhi_predictions = getattr(model, "test_vhi_predictions", None)
    if cfg.split != "val" and vhi_predictions is not None:  # a VHI network: its detected pairs, best first
        write_json(out / "vhi_predictions.json", vhi_predictions)
        print(f"wrote {out / 'vhi_predictions.json'} ({len(vhi_predictions)} pairs)")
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
