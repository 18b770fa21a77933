"""vusnet-eval and vusnet-predict on a checkpoint: the flat metric keys, the table, overlays and JSON."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch

from vusnet.lit import VUSLitModule
from vusnet.models.toy import toy_batch

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # each test runs an entry point in a subprocess on a built world
WORLD = [
    "data.image_size=[160,128]",
    "data.num_workers=0",
    *(
        f"++data.world.{k}={v}"
        for k, v in dict(
            num_images=2, num_test_images=2, resolution="[160,128]", seed=3, num_models=3, workers=1
        ).items()
    ),
    *(
        f"++data.val_world.{k}={v}"
        for k, v in dict(
            num_images=0, num_test_images=1, resolution="[160,128]", seed=4, num_models=3, workers=1
        ).items()
    ),
]
MODEL = {
    "backbone": "mobilenet_v3",
    "backbones": "single_trainable",
    "norm": "bn",
    "min_size": 128,
    "max_size": 160,
    "rpn_pre_nms_top_n_test": 50,
    "rpn_post_nms_top_n_test": 20,
}


class _Toy(torch.utils.data.Dataset):
    def __len__(self):
        return 2

    def __getitem__(self, i):
        images, targets = toy_batch(1, 128, 160, seed=i)
        return images[0], targets[0]


@pytest.fixture(scope="module")
def checkpoint(module_tmp_path) -> Path:
    """A checkpoint of a 2-step fit of a small network (its numbers do not matter, its format does)."""
    out = module_tmp_path
    torch.manual_seed(0)
    with pytest.warns(UserWarning, match="randomly initialised"):
        lit = VUSLitModule(model=MODEL, warmup_iters=0, train_image_every_n_steps=0, val_images=0)
    loader = torch.utils.data.DataLoader(_Toy(), batch_size=1, collate_fn=lambda b: tuple(zip(*b, strict=True)))
    trainer = L.Trainer(
        max_steps=2,
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=out,
    )
    trainer.fit(lit, train_dataloaders=loader)
    path = out / "fit.ckpt"
    trainer.save_checkpoint(path)
    return path


def _run(module: str, args: list[str], outputs: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "VUSNET_OUTPUTS": str(outputs)}
    proc = subprocess.run(
        [sys.executable, "-m", module, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def test_eval_writes_flat_metrics_and_prints_a_table(checkpoint, tmp_path):
    run_dir = tmp_path / "eval"
    proc = _run("vusnet.cli.eval", [f"ckpt_path={checkpoint}", *WORLD, f"hydra.run.dir={run_dir}"], tmp_path)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    for key in (
        "test/bbox_map",
        "test/segm_map",
        "test/part_map",
        "test/state_match",
        "test/bbox_max_iou",
        "test/segm_max_iou",
        "test/bbox_map_car_uncommon",
    ):
        assert key in metrics, key
        assert metrics[key] is None or 0.0 <= metrics[key] <= 1.0, (key, metrics[key])
        assert key in proc.stdout
    assert "metrics.json" in proc.stdout

    missing = tmp_path / "nope.ckpt"
    env = {**os.environ, "VUSNET_OUTPUTS": str(tmp_path)}
    bad = subprocess.run(
        [sys.executable, "-m", "vusnet.cli.eval", f"ckpt_path={missing}", *WORLD, f"hydra.run.dir={tmp_path / 'bad'}"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
    )
    assert bad.returncode != 0 and "nope.ckpt" in bad.stdout + bad.stderr


def test_predict_writes_overlays_and_json(checkpoint, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    for i in range(2):
        cv2.imwrite(str(images / f"frame{i}.jpg"), rng.integers(0, 255, (128, 160, 3), dtype=np.uint8))
    out = tmp_path / "pred"
    proc = _run(
        "vusnet.cli.predict",
        [
            f"ckpt_path={checkpoint}",
            f"input={images}",
            f"output={out}",
            "score_thresh=0.0",
            f"hydra.run.dir={tmp_path / 'run'}",
        ],
        tmp_path,
    )
    for i in range(2):
        overlay = cv2.imread(str(out / f"frame{i}.jpg.png"))
        assert overlay is not None and overlay.shape[:2] == (128, 160)
        doc = json.loads((out / f"frame{i}.jpg.json").read_text())
        assert (doc["width"], doc["height"]) == (160, 128)
        for inst in doc["instances"]:
            assert inst["category"] in ("car", "car_uncommon") and len(inst["box_xyxy"]) == 4
            assert set(inst["states"]) and "counts" in inst["mask"]
    assert "wrote 2 overlays" in proc.stdout


def test_eval_on_the_training_edits_names_its_metrics_apart(checkpoint, tmp_path):
    """split=train_edits evaluates the training images with an edit draw of its own; its metrics are
    train_edits/*, so that nothing computed on training images reads as a test or validation figure."""
    run_dir = tmp_path / "edits"
    edits = ["augment.edit.p_edit=1.0", "augment.edit.min_area=100", "augment.edit.min_part_pixels=5"]  # tiny cars
    args = [f"ckpt_path={checkpoint}", *WORLD, *edits, "split=train_edits", "edit_epoch=7", f"hydra.run.dir={run_dir}"]
    proc = _run("vusnet.cli.eval", args, tmp_path)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics and all(k.startswith("train_edits/") for k in metrics), sorted(metrics)[:5]
    assert "train_edits/gtbox_part_iou" in metrics and "train_edits/part_map" in metrics
    assert "test/" not in proc.stdout
    env = {**os.environ, "VUSNET_OUTPUTS": str(tmp_path)}
    unedited = subprocess.run(
        [sys.executable, "-m", "vusnet.cli.eval", *[a for a in args[:-1] if a not in edits], "augment=none"]
        + [f"hydra.run.dir={tmp_path / 'none'}"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
    )
    assert unedited.returncode != 0 and "not edited (augment=none)" in unedited.stdout + unedited.stderr
