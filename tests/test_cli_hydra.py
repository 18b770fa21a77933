"""vusnet-bench and vusnet-render-poses are Hydra apps: NAME shorthand, option shorthand, hydra.run.dir."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from vusnet.cli.bench import BENCHMARKS, hydra_argv
from vusnet.paths import CONF_DIR, SHARED_DIR

REPO = Path(__file__).resolve().parent.parent


def test_shorthands_become_hydra_overrides():
    assert hydra_argv(["augment", "fidelity=true", "hydra.run.dir=outputs/x"]) == [
        "bench=augment",
        "bench.fidelity=true",
        "hydra.run.dir=outputs/x",
    ]
    assert hydra_argv(["-m", "train", "backbone=resnet18,resnet50", "paths.output_root=/o", "+extra=1"]) == [
        "-m",
        "bench=train",
        "bench.backbone=resnet18,resnet50",
        "paths.output_root=/o",
        "+bench.extra=1",
    ]
    assert hydra_argv(["--cfg", "job", "raster", "bench.repeat=2"]) == [
        "--cfg",
        "job",
        "bench=raster",
        "bench.repeat=2",
    ]
    with pytest.raises(SystemExit, match="unexpected 'vhi'"):
        hydra_argv(["raster", "vhi"])


class _Defaults(Exception):
    pass


def _module_defaults(name: str) -> dict:
    """The defaults a benchmark module's main() gives parse_kv (the module stays their home)."""
    module = importlib.import_module(f"vusnet.bench.{name}")

    def capture(argv, defaults):
        raise _Defaults(defaults)

    original = module.parse_kv
    module.parse_kv = capture
    try:
        module.main([])
    except _Defaults as got:
        return got.args[0]
    finally:
        module.parse_kv = original
    raise AssertionError(f"vusnet.bench.{name}.main did not call parse_kv")


@pytest.mark.parametrize("name", BENCHMARKS)
def test_each_bench_config_lists_the_module_options_and_defaults(name):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="bench", overrides=[f"bench={name}"])
    opts = OmegaConf.to_container(cfg.bench, resolve=True)
    assert opts.pop("name") == name
    defaults = _module_defaults(name)
    assert set(opts) == set(defaults), name
    for key, value in defaults.items():
        got = opts[key]
        if isinstance(value, str) and value.startswith(str(SHARED_DIR)):
            assert Path(got).resolve() == Path(value).resolve(), key
        else:
            assert got == value and type(got) is type(value), (key, got, value)


def test_every_benchmark_module_has_a_config():
    helpers = {"__init__", "common", "numpy_zbuffer", "raycast_reference"}
    modules = {p.stem for p in (REPO / "vusnet" / "bench").glob("*.py")} - helpers
    assert modules == set(BENCHMARKS), "add conf/bench/<name>.yaml for: " + ", ".join(sorted(modules - set(BENCHMARKS)))


def _run(args: list[str], cwd: Path, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_bench_command_takes_hydra_run_dir(tmp_path):
    env = {**os.environ, "VUSNET_OUTPUTS": str(tmp_path)}
    proc = _run(
        [
            sys.executable,
            "-m",
            "vusnet.cli.bench",
            "augment",
            "fidelity=true",
            "hydra.run.dir=outputs/x",
            "--cfg",
            "job",
        ],
        REPO,
        env,
    )
    assert proc.returncode == 0, proc.stderr
    cfg = OmegaConf.create(proc.stdout)
    assert cfg.bench.name == "augment" and cfg.bench.fidelity is True and cfg.bench.repeat == 3
    bad = _run([sys.executable, "-m", "vusnet.cli.bench", "nope"], REPO, env)
    assert bad.returncode != 0 and "Could not find 'bench/nope'" in bad.stderr and "raster" in bad.stderr


needs_shared = pytest.mark.skipif(
    not (SHARED_DIR / "apollocar3d" / "car_poses").is_dir(), reason=f"no ApolloCar3D material under {SHARED_DIR}"
)


@needs_shared
def test_bench_runs_into_the_given_run_dir(tmp_path):
    env = {**os.environ, "VUSNET_OUTPUTS": str(tmp_path / "outputs")}
    run_dir = tmp_path / "run"
    args = ["raster", "repeat=1", "accuracy=false", f"hydra.run.dir={run_dir}"]
    proc = _run([sys.executable, "-m", "vusnet.cli.bench", *args], tmp_path, env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "outputs" / "bench" / "raster.json").read_text())
    assert set(result["speed"]) == {"full", "half"} and result["speed"]["half"]["covered_pixels"] > 0
    assert "accuracy" not in result
    assert (run_dir / ".hydra" / "overrides.yaml").is_file()


@needs_shared
def test_render_poses_is_a_hydra_app(tmp_path):
    env = {**os.environ, "VUSNET_OUTPUTS": str(tmp_path / "outputs")}
    args = [sys.executable, "-m", "vusnet.cli.render_poses", "num=2", "width=160", f"hydra.run.dir={tmp_path / 'run'}"]
    proc = _run(args, tmp_path, env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    import cv2

    sheet = cv2.imread(str(tmp_path / "outputs" / "poses_preview.png"))
    assert sheet.shape == (128, 320, 3)  # 2 tiles of 160 x round(160 * 2710 / 3384) side by side
    assert (tmp_path / "run" / ".hydra" / "config.yaml").is_file()
