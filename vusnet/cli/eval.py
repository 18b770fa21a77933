"""``vusnet-eval ckpt_path=... [data=...] [split=test|val|train_edits]``: evaluate a checkpoint.

Prints the metrics as a table and writes ``metrics.json`` (flat keys such as ``test/bbox_map``,
``test/segm_map``, ``test/part_map``, ``test/state_match``, ``test/bbox_max_iou``, ``test/segm_max_iou``)
into the run folder. A VHI checkpoint (``model=vhi``; evaluate it with ``data=synthetic_vhi`` or a VUS
COCO file with people) adds ``test/vhi_det_map``, ``test/vhi_desc_match``, ``test/vhi_desc_map``, their
``test/vhi_gt_*`` values on GT boxes, ``test/person_bbox_map``, ``test/kp_map``, and writes
``vhi_predictions.json`` beside ``metrics.json``: a list of ``{image_id, person_box, vehicle_box,
interaction, part, score, ...}`` (boxes ``[x0, y0, x1, y1]`` pixels of the evaluated image).

The data: a checkpoint of a ``vusnet-train`` run (``RUN/checkpoints/*.ckpt`` or ``RUN/*.ckpt`` beside
``RUN/.hydra/config.yaml``) is evaluated on that run's data config (its world, image size, categories and
seed; this machine's ``paths``), with the command line's ``data.*`` overrides applied on top. ``data=NAME``
on the command line (or ``data_from_run=false``, or a checkpoint outside a run folder) composes
``conf/data/NAME.yaml`` instead (default ``synthetic``). The first line printed says which was used.
"""

from __future__ import annotations

import math
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf, open_dict

from vusnet.paths import CONF_DIR


def run_config_of(ckpt: Path) -> Path | None:
    """``RUN/.hydra/config.yaml`` of the ``vusnet-train`` run that holds ``ckpt`` (``RUN/checkpoints/x.ckpt``
    or ``RUN/x.ckpt``), or None."""
    ckpt = Path(ckpt).resolve()
    for run in (ckpt.parent.parent, ckpt.parent):
        config = run / ".hydra" / "config.yaml"
        if config.is_file():
            return config
    return None


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def _data_overrides(overrides: list[str]) -> tuple[str | None, list[str]]:
    """``(NAME of a data=NAME group choice or None, the data.* key overrides)`` among ``overrides``."""
    group = next((o.split("=", 1)[1] for o in overrides if _key(o) == "data"), None)
    return group, [o for o in overrides if _key(o).startswith("data.")]


def _task_overrides() -> list[str]:
    from hydra.core.hydra_config import HydraConfig

    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


def select_data(cfg: DictConfig, overrides: list[str]) -> str:
    """Set ``cfg.data`` to the data config to evaluate on and return a line saying which it is.

    The checkpoint's run's ``data`` (resolved against that run's config, with ``cfg.paths`` of this
    machine) with the ``data.*`` entries of ``overrides`` applied as Hydra applies them, unless
    ``overrides`` choose a group (``data=NAME``), ``cfg.data_from_run`` is false or the checkpoint is
    not in a run folder: then ``cfg.data`` stays as composed. Raises ``SystemExit`` naming the file when
    the run's config cannot be read or an override does not apply to it."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.override_parser.overrides_parser import OverridesParser

    group, keys = _data_overrides(overrides)
    if group is not None:
        return f"data: data={group} from the command line (conf/data/{group}.yaml){_listed(keys)}"
    config = run_config_of(Path(cfg.ckpt_path)) if cfg.get("data_from_run", True) else None
    if config is None:
        why = "data_from_run=false" if not cfg.get("data_from_run", True) else "no .hydra/config.yaml beside it"
        return f"data: data={_composed_choice()} (the eval default; {why}){_listed(keys)}"
    try:
        run = OmegaConf.load(config)
    except Exception as e:  # noqa: BLE001 - YAML and OmegaConf raise many kinds
        raise SystemExit(f"{config}: unreadable run config ({type(e).__name__}: {e}); pass data=NAME") from None
    if not OmegaConf.is_dict(run) or not OmegaConf.is_dict(run.get("data")):
        raise SystemExit(f"{config}: no data config in this run config; pass data=NAME")
    OmegaConf.set_struct(run, False)
    if cfg.get("paths") is not None:  # this machine's folders (the world cache) instead of the run's
        run.paths = cfg.paths
    OmegaConf.set_struct(run, True)  # as in composition: a new key needs "+" (a misspelt one is refused)
    try:
        ConfigLoaderImpl._apply_overrides_to_config(OverridesParser.create().parse_overrides(keys), run)
        data = OmegaConf.to_container(run.data, resolve=True)
    except Exception as e:  # noqa: BLE001 - Hydra and OmegaConf raise many kinds
        raise SystemExit(f"{config}: its data config with {keys}: {type(e).__name__}: {e}") from None
    with open_dict(cfg):
        cfg.data = data
    run_choice = _run_choice(config)
    return f"data: the run's data config ({config}{f', data={run_choice}' if run_choice else ''}){_listed(keys)}"


def _listed(keys: list[str]) -> str:
    return f" with {' '.join(keys)}" if keys else ""


def _run_choice(config: Path) -> str | None:
    """The ``data`` group the run chose (its ``.hydra/hydra.yaml``), or None when it cannot be read."""
    try:
        return str(OmegaConf.load(config.parent / "hydra.yaml").hydra.runtime.choices.data)
    except Exception:  # noqa: BLE001 - the line printed only leaves the name out
        return None


def _composed_choice() -> str:
    """The ``data`` group this Hydra job composed (``synthetic`` by default)."""
    from hydra.core.hydra_config import HydraConfig

    return str(HydraConfig.get().runtime.choices.get("data")) if HydraConfig.initialized() else "(as composed)"


def _train_edits(cfg: DictConfig, model, datamodule, trainer) -> dict[str, float]:
    """The test metrics on the training images as the training edits them, in the draw of epoch
    ``cfg.edit_epoch``, renamed ``train_edits/*``: they say whether the heads learnt from the edits, not how
    well they do on unseen images."""
    from datamodules.augmented import AugmentedDataset

    train = datamodule.dataset("train")
    if not isinstance(train, AugmentedDataset):
        raise SystemExit(
            f"split=train_edits: the data config's train split is a {type(train).__name__}, not edited on the "
            "fly (datamodules.augmented.AugmentedDataset)"
        )
    if train.edit is None:
        raise SystemExit("split=train_edits: the data config's training images are not edited (augment=none)")
    train.int_epoch = int(cfg.edit_epoch)
    datamodule.datasets["test"] = train
    trainer.test(model, datamodule=datamodule, verbose=False)  # its table would name them test/*
    return {f"train_edits/{k.split('/', 1)[1]}": v for k, v in model.test_metrics.items()}


def evaluate(cfg: DictConfig, overrides: list[str] | None = None) -> dict[str, float]:
    """Test (or validate, ``split=val``; or the training images' edits, ``split=train_edits``)
    ``cfg.ckpt_path``; ``overrides``: the command line (default: this Hydra job's), which decides the data
    config (:func:`select_data`)."""
    import lightning as L
    from hydra.utils import instantiate

    from augment.io import write_json
    from vusnet.checkpoints import load_module
    from vusnet.config_checks import EVAL_CHECKS, check_config
    from vusnet.lit import lit_class_of

    print(select_data(cfg, _task_overrides() if overrides is None else overrides))
    check_config(cfg, EVAL_CHECKS)
    ckpt = Path(cfg.ckpt_path)
    L.seed_everything(cfg.seed, workers=True)
    model = load_module(lit_class_of(ckpt), ckpt, map_location="cpu")
    datamodule = instantiate(cfg.data)
    trainer = instantiate(cfg.trainer)
    if cfg.split == "val":
        trainer.validate(model, datamodule=datamodule)
        metrics = model.val_metrics
    elif cfg.split == "train_edits":
        metrics = _train_edits(cfg, model, datamodule, trainer)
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
