"""Output and config folders: one resolver (augment.paths) for Python and the Hydra configs."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_dir

from augment.paths import cache_dir, output_root, source_root
from vusnet.paths import CONF_DIR, find_conf_dir


def test_output_root_follows_the_environment_at_each_call(monkeypatch, tmp_path):
    monkeypatch.delenv("VUSNET_OUTPUTS", raising=False)
    monkeypatch.delenv("VUSNET_ROOT", raising=False)
    monkeypatch.chdir(tmp_path)
    assert output_root() == tmp_path / "outputs"
    monkeypatch.setenv("VUSNET_ROOT", str(tmp_path / "root"))
    assert output_root() == tmp_path / "root" / "outputs"
    monkeypatch.setenv("VUSNET_OUTPUTS", str(tmp_path / "elsewhere"))
    assert output_root() == tmp_path / "elsewhere"
    assert cache_dir("synth") == tmp_path / "elsewhere" / "cache" / "synth"


def test_configs_resolve_outputs_with_the_same_function(monkeypatch, tmp_path):
    monkeypatch.setenv("VUSNET_OUTPUTS", str(tmp_path / "out"))
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["experiment=smoke"])
    assert cfg.paths.output_root == str(tmp_path / "out")
    assert cfg.paths.cache_dir == str(tmp_path / "out" / "cache")


def test_checkout_layout_reads_its_own_conf():
    root = source_root()
    assert root is not None and (root / "pyproject.toml").is_file()
    assert find_conf_dir() == root / "conf" == CONF_DIR


def test_missing_configs_name_where_they_were_looked_for(monkeypatch, tmp_path):
    import vusnet.paths as paths

    monkeypatch.setattr(paths, "source_root", lambda: tmp_path)
    monkeypatch.setattr(paths, "__file__", str(tmp_path / "vusnet" / "paths.py"))
    with pytest.raises(FileNotFoundError, match="train.yaml") as err:
        paths.find_conf_dir()
    assert str(tmp_path / "conf") in str(err.value)
