"""``vusnet-train``: fit (and test) a model on a Hydra-composed configuration (conf/train.yaml).

    vusnet-train                                   # the CPU-sized default on the built-in synthetic world
    vusnet-train experiment=smoke                  # a 2-step fit + eval on a tiny world
    vusnet-train -m experiment=cmp_ours_our_data,cmp_maskrcnn_our_data   # a sweep
    vusnet-train resume=outputs/runs/2026-12-12/10-00-00 trainer.max_epochs=20

``train(cfg)`` instantiates data, model, callbacks, loggers and trainer, fits, tests and returns the
metrics (so a sweeper can optimise ``optimized_metric``). ``resume=<run dir>`` continues a run in place:
its own saved config with new overrides applied, its last checkpoint, and its TensorBoard run.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from vusnet.paths import CONF_DIR

log = logging.getLogger(__name__)

# ${scaled:N,f}: N times f rounded, at least 1 (training-set sizes of the paper scaled to a budget).
OmegaConf.register_new_resolver("scaled", lambda n, f: max(1, int(round(float(n) * float(f)))), replace=True)


#: Metrics printed at the end of a run (all of them are in metrics.json).
HEADLINE_METRICS = ("bbox_map", "segm_map", "part_map", "state_match", "bbox_max_iou", "segm_max_iou",
                    "bbox_map_car_uncommon", "segm_map_car_uncommon")


def _instantiate_all(group: DictConfig | None) -> list:
    from hydra.utils import instantiate

    if not group:
        return []
    return [instantiate(c) for c in group.values() if c is not None and "_target_" in c]


def _checkpoint_step(ckpt_path: Path) -> int:
    import torch

    return int(torch.load(ckpt_path, map_location="cpu", weights_only=False).get("global_step", 0))


def _flat_metrics(metrics: dict) -> dict[str, float]:
    out = {}
    for k, v in metrics.items():
        try:
            f = float(v)
        except (TypeError, ValueError):
            continue
        out[k] = f if math.isfinite(f) else None
    return out


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit, optionally test, write ``metrics.json`` in the run folder; return the metrics."""
    import lightning as L
    from hydra.utils import instantiate

    L.seed_everything(cfg.seed, workers=True)
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = cfg.get("ckpt_path")
    if ckpt_path:
        ckpt_path = Path(ckpt_path)
        if not ckpt_path.is_file():
            raise FileNotFoundError(f"ckpt_path={ckpt_path}: no such checkpoint")
        if "tensorboard" in (cfg.get("logger") or {}):
            # Events logged after the checkpoint by the run we continue are dropped, so no step repeats.
            OmegaConf.set_struct(cfg, False)
            cfg.logger.tensorboard.purge_step = _checkpoint_step(ckpt_path) + 1
            OmegaConf.set_struct(cfg, True)

    log.info("data: %s", cfg.data.get("_target_"))
    datamodule = instantiate(cfg.data)
    model = instantiate(cfg.model)
    callbacks = _instantiate_all(cfg.get("callbacks"))
    loggers = _instantiate_all(cfg.get("logger"))
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)

    trainer.fit(model, datamodule=datamodule, ckpt_path=str(ckpt_path) if ckpt_path else None)
    metrics = _flat_metrics(trainer.callback_metrics)
    if cfg.get("run_test", True) and datamodule.factories.get("test") is not None:
        best = next((c.best_model_path for c in callbacks if getattr(c, "monitor", None) and c.best_model_path), "")
        test_metrics = trainer.test(model, datamodule=datamodule, ckpt_path=best or None)
        for d in test_metrics:
            metrics.update(_flat_metrics(d))
    if trainer.is_global_zero:
        (output_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True))
        ckpt_dir = next((c.dirpath for c in callbacks if getattr(c, "dirpath", None)), None)
        print(f"\nrun folder:   {output_dir}")
        print(f"checkpoints:  {ckpt_dir}")
        if loggers:
            print(f"tensorboard:  tensorboard --logdir {loggers[0].log_dir}")
        print(f"metrics:      {output_dir / 'metrics.json'}")
        shown = {k: v for k, v in metrics.items() if k.split("/", 1)[-1] in HEADLINE_METRICS}
        for k in sorted(shown):
            print(f"  {k:32s} {shown[k]:.4f}" if shown[k] is not None else f"  {k:32s} missing")
    return metrics


def optimized_value(cfg: DictConfig, metrics: dict) -> float | None:
    name = cfg.get("optimized_metric")
    if not name:
        return None
    if name not in metrics or metrics[name] is None:
        log.warning("optimized_metric %s was not logged; available: %s", name, sorted(metrics))
        return None
    return metrics[name]


@hydra.main(config_path=str(CONF_DIR), config_name="train", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> float | None:
    return optimized_value(cfg, train(cfg))


def resume_argv(argv: list[str]) -> list[str]:
    """Rewrite ``resume=<run dir> [overrides]`` into a Hydra command line continuing that run in place."""
    rest = [a for a in argv if not a.startswith("resume=")]
    run_dir = Path(next(a for a in argv if a.startswith("resume=")).split("=", 1)[1]).resolve()
    config = run_dir / ".hydra" / "config.yaml"
    if not config.is_file():
        raise SystemExit(f"resume={run_dir}: no .hydra/config.yaml there (not a vusnet-train run folder)")
    last = run_dir / "checkpoints" / "last.ckpt"
    if not last.is_file():
        raise SystemExit(f"resume={run_dir}: no checkpoints/last.ckpt to continue from")
    overrides = [a for a in rest if not a.startswith("-")]
    if overrides:
        print(f"resuming {run_dir} with overrides: {' '.join(overrides)}")
    else:
        print(f"resuming {run_dir}")
    return [f"--config-path={run_dir / '.hydra'}", "--config-name=config",
            f"hydra.run.dir={run_dir}", f"hydra.searchpath=[file://{CONF_DIR}]",
            f"++ckpt_path={last}", *rest]


def main() -> None:
    argv = sys.argv[1:]
    if any(a.startswith("resume=") for a in argv):
        sys.argv = [sys.argv[0], *resume_argv(argv)]
    _hydra_main()


if __name__ == "__main__":
    main()
