"""VHI end to end: ``vusnet-train experiment=vhi_smoke`` fits and checkpoints, ``vusnet-eval`` of the
checkpoint on the same world with people writes the VHI metric keys and ``vhi_predictions.json``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow
# The test world of experiment=vhi_smoke (the eval composes data=synthetic_vhi and names it again).
SMOKE_WORLD = [
    "data=synthetic_vhi",
    "data.num_workers=0",
    "data.image_size=[212,169]",
    "++data.world={num_images:4,num_test_images:3,resolution:[424,339],seed:0,people_fraction:1.0,max_people:3}",
    "++data.val_world={num_images:0,num_test_images:2,resolution:[424,339],seed:1000,people_fraction:1.0,max_people:3}",
]
METRIC_KEYS = (
    "test/vhi_det_map",
    "test/vhi_desc_match",
    "test/vhi_desc_map",
    "test/vhi_gt_det_map",
    "test/vhi_gt_desc_match",
    "test/vhi_gt_desc_map",
    "test/person_bbox_map",
    "test/kp_map",
    "test/bbox_map",
)


def _run(module: str, args: list[str], env: dict) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, "-m", module, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=1500
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def test_vhi_smoke_fit_checkpoint_eval(tmp_path, body):
    from augment.human.asset import default_asset_path

    # Outputs in tmp_path; the body asset the `body` fixture made sure of (not rebuilt there).
    env = {**os.environ, "VUSNET_OUTPUTS": str(tmp_path), "VUSNET_HUMAN_ASSET": str(default_asset_path())}
    run = tmp_path / "run"
    _run("vusnet.cli.train", ["experiment=vhi_smoke", "logger=none", f"hydra.run.dir={run}"], env)
    train_metrics = json.loads((run / "metrics.json").read_text())
    for key in (*METRIC_KEYS, "val/vhi_gt_det_map"):
        assert key in train_metrics, key
    # The smoke world has people at opened parts: GT pairs exist, so the GT-box mAP is a number.
    assert train_metrics["test/vhi_gt_det_map"] is not None and 0.0 <= train_metrics["test/vhi_gt_det_map"] <= 1.0
    ckpt = run / "checkpoints" / "last.ckpt"
    assert ckpt.is_file()

    out = tmp_path / "eval"
    proc = _run("vusnet.cli.eval", [f"ckpt_path={ckpt}", *SMOKE_WORLD, f"hydra.run.dir={out}"], env)
    metrics = json.loads((out / "metrics.json").read_text())
    for key in METRIC_KEYS:
        assert key in metrics, key
        assert metrics[key] is None or 0.0 <= metrics[key] <= 1.0, (key, metrics[key])
        assert key in proc.stdout
    assert metrics["test/vhi_gt_det_map"] is not None
    predictions = json.loads((out / "vhi_predictions.json").read_text())
    assert isinstance(predictions, list)
    for p in predictions:
        assert {"image_id", "person_box", "vehicle_box", "interaction", "part", "score"} <= set(p)
        assert len(p["person_box"]) == 4 and len(p["vehicle_box"]) == 4 and 0.0 <= p["score"] <= 1.0
    for image_id in {p["image_id"] for p in predictions}:  # best first within each image
        scores = [p["score"] for p in predictions if p["image_id"] == image_id]
        assert scores == sorted(scores, reverse=True)
