"""Configuration values out of range are refused when an entry point starts, naming the key."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from vusnet.config_checks import EVAL_CHECKS, PREDICT_CHECKS, ConfigError, check_config, check_train_config
from vusnet.paths import CONF_DIR

REPO = Path(__file__).resolve().parents[1]


def _compose(name: str, overrides: list[str]):
    from hydra import compose, initialize_config_dir

    import vusnet.cli.train  # noqa: F401  (registers ${scaled:...})

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=overrides)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("augment.edit.p_edit=2.0", "config key 'augment.edit.p_edit': expected a probability in [0, 1], got 2.0"),
        ("augment.edit.angle_fraction=[0.9,0.2]", "config key 'augment.edit.angle_fraction': expected [lo, hi]"),
        ("data.image_size=[0,0]", "config key 'data.image_size': expected [width, height], two integers >= 1"),
        ("data.world.resolution=[846,0]", "config key 'data.world.resolution'"),
        ("data.world.num_images=-1", "config key 'data.world.num_images': expected an integer >= 0, got -1"),
        ("data.batch_size=0", "config key 'data.batch_size': expected an integer >= 1, got 0"),
        ("trainer.max_epochs=0", "config key 'trainer.max_epochs'"),
        (
            "model.model.mixed_precision=fp16",
            "config key 'model.model.mixed_precision': expected one of 'off', 'bf16', 'auto', got 'fp16'",
        ),
    ],
)
def test_train_config_out_of_range_names_the_key(override, message):
    with pytest.raises(ConfigError) as ei:
        check_train_config(_compose("train", [override]))
    assert message in str(ei.value)


def test_default_configs_pass():
    check_train_config(_compose("train", []))
    check_train_config(_compose("train", ["experiment=smoke"]))
    check_config(_compose("eval", ["ckpt_path=x.ckpt"]), EVAL_CHECKS)
    check_config(_compose("predict", ["ckpt_path=x.ckpt", "input=a"]), PREDICT_CHECKS)
    # the training set is no evaluation split; its edits drawn anew are (split=train_edits)
    refused = "config key 'split': expected one of 'val', 'test', 'train_edits', got 'train'"
    with pytest.raises(ConfigError, match=refused):
        check_config(_compose("eval", ["ckpt_path=x.ckpt", "split=train"]), EVAL_CHECKS)
    with pytest.raises(ConfigError, match="config key 'score_thresh'"):
        check_config(_compose("predict", ["ckpt_path=x", "input=a", "score_thresh=1.5"]), PREDICT_CHECKS)


def test_vusnet_train_stops_at_start_and_records_the_key(tmp_path):
    run_dir = tmp_path / "run"
    env = dict(os.environ, VUSNET_OUTPUTS=str(tmp_path))
    env.pop("VUSNET_JOB_ARGV", None)
    proc = subprocess.run(
        [sys.executable, "-m", "vusnet.cli.train", "augment.edit.p_edit=2.0", f"hydra.run.dir={run_dir}"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode != 0
    assert "config key 'augment.edit.p_edit': expected a probability in [0, 1], got 2.0" in proc.stderr
    status = json.loads((run_dir / "status.json").read_text())
    assert status["status"] == "failed" and status["error"].startswith("ConfigError: config key 'augment.edit.p_edit'")
    assert not (tmp_path / "cache").exists()  # refused before any world was built
