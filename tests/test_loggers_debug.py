"""Logger, debug and callback configs compose with the real conf/ and build what they name."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf, open_dict

from vusnet.cli.extras import MissingExtraError, config_tree, instantiate_loggers, print_config
from vusnet.paths import CONF_DIR

REPO = Path(__file__).resolve().parent.parent


def _compose(*overrides: str):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="train", overrides=list(overrides), return_hydra_config=False)


def _with_output_dir(cfg, path: Path):
    with open_dict(cfg):
        cfg.paths.output_dir = str(path)
        cfg.paths.output_root = str(path)
    return cfg


def test_csv_and_tensorboard_loggers_write_into_the_run(tmp_path):
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    cfg = _with_output_dir(_compose("logger=many"), tmp_path)
    assert set(cfg.logger) == {"csv", "tensorboard"}
    loggers = instantiate_loggers(cfg.logger)
    assert sorted(type(lg).__name__ for lg in loggers) == ["CSVLogger", "TensorBoardLogger"]
    csv = next(lg for lg in loggers if isinstance(lg, CSVLogger))
    csv.log_metrics({"val/segm_map": 0.25}, step=3)
    csv.save()
    assert (tmp_path / "csv" / "metrics.csv").read_text().splitlines()[1].split(",") == ["3", "0.25"]
    tb = next(lg for lg in loggers if isinstance(lg, TensorBoardLogger))
    assert Path(tb.log_dir) == tmp_path / "tensorboard"


@pytest.mark.parametrize(("name", "module", "key"), [("mlflow", "mlflow", "mlflow"), ("wandb", "wandb", "wandb")])
def test_optional_loggers_name_their_extra(name, module, key, tmp_path, monkeypatch):
    cfg = _with_output_dir(_compose(f"logger={name}"), tmp_path)
    if name == "mlflow":
        assert cfg.logger.mlflow.tracking_uri == f"file:{tmp_path}/mlflow"
    else:
        assert cfg.logger.wandb.offline is True and list(cfg.logger.wandb.tags) == ["dev"]
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == module else real(n, *a))
    with pytest.raises(MissingExtraError, match=rf"logger\.{key}: .* needs the '{module}' package.*vusnet\[{module}\]"):
        instantiate_loggers(cfg.logger)


def test_debug_configs_override_the_experiment():
    base = _compose("experiment=tiny")
    assert base.trainer.get("fast_dev_run") in (None, False) and base.task_name == "train"
    fdr = _compose("experiment=tiny", "debug=fdr")
    assert fdr.trainer.fast_dev_run is True and fdr.logger is None and fdr.task_name == "debug"
    assert list(fdr.tags) == ["debug"] and fdr.trainer.detect_anomaly is True
    over = _compose("experiment=tiny", "debug=overfit")
    assert over.trainer.overfit_batches == 3 and over.trainer.max_epochs == 20
    lim = _compose("debug=limit")
    assert (lim.trainer.limit_train_batches, lim.trainer.limit_val_batches, lim.trainer.max_epochs) == (0.05, 0.1, 3)
    prof = _compose("debug=profiler")
    assert prof.trainer.profiler._target_.endswith("SimpleProfiler")


def test_experiment_keys_beat_the_defaults():
    """Experiments set top-level keys (optimized_metric, run_test): train.yaml's own values must not win."""
    assert _compose("experiment=cmp_ours_ours").optimized_metric == "val/bbox_max_iou"
    aux = _compose("experiment=pretrain_aux")
    assert aux.run_test is False and aux.optimized_metric == "val/bbox_map"
    assert _compose().optimized_metric == "val/segm_map"


def test_early_stopping_config_adds_the_callback():
    from hydra.utils import instantiate

    cfg = _compose("callbacks=early_stopping", "callbacks.early_stopping.patience=5")
    assert {"step_checkpoint", "best_checkpoint", "early_stopping"} <= set(cfg.callbacks)
    es = instantiate(cfg.callbacks.early_stopping)
    assert type(es).__name__ == "EarlyStopping" and es.patience == 5 and es.monitor == "val/segm_map"
    assert es.mode == "max"


def test_print_config_prints_a_tree(capsys):
    cfg = _compose("experiment=tiny")
    text = config_tree(cfg, resolve=False)
    lines = text.splitlines()
    assert lines[0] == "CONFIG" and lines[1] == "├── data"
    assert "├── model" in lines and any(line.startswith("│   ") for line in lines)
    assert lines[-1].startswith("    ") or lines[-1].startswith("└── ")
    print_config(cfg)
    assert "CONFIG" in capsys.readouterr().out
    OmegaConf.update(cfg, "extras.print_config", False)
    print_config(cfg)
    assert capsys.readouterr().out == ""


def _debug_run(tmp_path, *overrides: str) -> tuple[subprocess.CompletedProcess, Path]:
    """``vusnet-train experiment=tiny OVERRIDES`` in a subprocess; the run folder is ``tmp_path / "r"``."""
    run = tmp_path / "r"
    env = {**os.environ, "VUSNET_OUTPUTS": str(tmp_path)}
    args = [sys.executable, "-m", "vusnet.cli.train", "experiment=tiny", *overrides, "hydra.run.dir=" + str(run)]
    proc = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc, run


@pytest.mark.slow
def test_fast_dev_run_trains_one_batch(tmp_path):
    proc, run = _debug_run(tmp_path, "debug=fdr")
    assert proc.stdout.startswith("CONFIG") or "\nCONFIG\n" in proc.stdout  # extras.print_config
    status = json.loads((run / "status.json").read_text())
    assert status["status"] == "completed" and status["tags"] == ["debug"]
    assert status["global_step"] == 1  # fast_dev_run: one training batch
    assert not (run / "tensorboard").exists()  # debug: no loggers


@pytest.mark.slow
def test_overfit_debug_run_completes_with_checkpoints(tmp_path):
    # debug=overfit replaces the training sampler; the checkpoints store the loader's state from it.
    proc, run = _debug_run(tmp_path, "debug=overfit", "run_test=false")
    status = json.loads((run / "status.json").read_text())
    assert status["status"] == "completed" and status["global_step"] == 4  # experiment=tiny's max_steps
    assert (run / "checkpoints" / "last.ckpt").is_file() and (run / "checkpoints" / "best.ckpt").is_file()
    assert "turning off the train dataloader shuffling" not in proc.stderr  # the sampler Lightning keeps
