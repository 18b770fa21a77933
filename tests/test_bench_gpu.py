"""``vusnet-bench gpu``: says "no GPU" and exits 0 without CUDA; its training loop runs on the CPU path."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from vusnet.bench import gpu


def test_without_a_gpu_it_says_so_and_runs_nothing(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    out = tmp_path / "gpu.json"
    result = gpu.main([f"out={out}"])
    assert result["gpu"] is False and "no GPU" in result["reason"]
    assert capsys.readouterr().out.startswith("no GPU: torch.cuda.is_available() is False")
    assert not out.exists()  # nothing measured, nothing written


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the CPU-only exit path")
def test_the_command_exits_0_on_a_machine_without_gpu():
    proc = subprocess.run(
        [sys.executable, "-m", "vusnet.cli.bench", "gpu"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert "no GPU" in proc.stdout


def test_unknown_option_and_bad_precision_are_errors():
    with pytest.raises(SystemExit, match="unknown option 'step'"):
        gpu.main(["step=3"])
    with pytest.raises(SystemExit, match="precision"):
        gpu.run(device="cpu", precision="fp8", root="unused")


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["32", "bf16-mixed"])
def test_the_training_loop_on_the_cpu_path(tmp_path, precision):
    """The same loop as on a GPU (real on-the-fly edits, a DataLoader worker, the two-backbone network),
    tiny: ResNet18 at 160x128 on a small world."""
    from datamodules.augmented import synthetic_world

    world = synthetic_world(
        dict(num_images=3, num_test_images=0, seed=2, resolution=[320, 256], num_models=3, workers=1),
        tmp_path / "synth",
    )
    out = tmp_path / "gpu.json"
    result = gpu.main(
        [
            "device=cpu",
            f"root={world}",
            "backbone=resnet18",
            "size=160x128",
            "steps=4",
            "warmup=1",
            "workers=1",
            f"precision={precision}",
            f"out={out}",
        ]
    )
    assert result["gpu"] is False and result["device_name"] == "cpu"
    assert result["steps_run"] == 4 and result["steps_timed"] == 3 and len(result["losses"]) == 4
    assert result["step_ms_median"] > 0 and result["images_per_s"] > 0
    assert 0 <= result["data_wait_fraction"] < 1
    assert result["loss_went_down"] == (result["loss_last_fifth"] < result["loss_first_fifth"])
    assert json.loads(out.read_text())["steps_run"] == 4
    assert result["config"]["precision"] == precision
