"""The VHI network in the user-facing commands: ``vusnet-predict`` of a VHI checkpoint (skeletons, pair
links and a ``vhi`` list per image or frame), of a VUS checkpoint (as before), ``vusnet-eval`` on the data
config of the checkpoint's run, and ``vusnet-train resume=`` of a VHI run.

The slow tests share one ``vusnet-train experiment=vhi_smoke`` run (:func:`vhi_run`)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import lightning as L
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from augment.vocab import INTERACTION_LABELS, MOVABLE_PARTS
from tests.test_faults_predict import _cfg, vus_ckpt  # noqa: F401  (the VUS checkpoint fixture)
from tests.test_vhi_end_to_end import REPO, SMOKE_WORLD, _run
from vusnet.cli.eval import select_data
from vusnet.cli.predict import infer, load_predictor, predict, prediction_json

VHI_KEYS = {"person_box", "vehicle_box", "interaction", "part", "score", "text"}


def _tensor(path: Path) -> torch.Tensor:
    from augment.io import read_image

    return torch.from_numpy(np.ascontiguousarray(read_image(path).transpose(2, 0, 1))).float().div_(255.0)


def _png(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


# ------------------------------------------------------------------------------------------- VUS as before
def test_predict_of_a_vus_checkpoint_is_the_vus_overlay_and_json(vus_ckpt, tmp_path):  # noqa: F811
    from tests.faults import write_png
    from vusnet.visualize import draw_prediction

    images = tmp_path / "in"
    write_png(images / "a.png", np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8))
    (overlay,) = predict(_cfg(vus_ckpt, images, tmp_path / "out"))
    model = load_predictor(_cfg(vus_ckpt, images, tmp_path / "out"))
    tensor = _tensor(images / "a.png")
    pred = infer(model, tensor, "cpu")
    assert "vhi" not in pred
    doc = json.loads((tmp_path / "out" / "a.png.json").read_text())
    assert list(doc) == ["image", "width", "height", "instances"]
    assert doc["instances"] == json.loads(json.dumps(prediction_json(pred, 0.0)))
    np.testing.assert_array_equal(_png(overlay), draw_prediction(tensor, pred, 0.0))


def test_predict_refuses_a_pair_threshold_out_of_range(tmp_path):
    from vusnet.config_checks import ConfigError

    cfg = _cfg(tmp_path / "none.ckpt", tmp_path, tmp_path / "out")
    cfg.pair_thresh = 1.5
    with pytest.raises(ConfigError, match="pair_thresh"):
        predict(cfg)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------- eval's data config
def _eval_cfg(tmp_path: Path, ckpt: Path, **extra):
    return OmegaConf.create(
        {
            "ckpt_path": str(ckpt),
            "seed": 7,
            "paths": {"cache_dir": str(tmp_path / "cache")},
            "data": {"_target_": "composed.Default", "image_size": [1, 1]},
            **extra,
        }
    )


def _fake_run(tmp_path: Path) -> Path:
    """A run folder whose config's data refers to the run's seed, the paths and itself."""
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.ckpt").write_bytes(b"")
    (run / ".hydra").mkdir()
    config = {
        "seed": 3,
        "paths": {"cache_dir": "/elsewhere"},
        "data": {
            "_target_": "run.Data",
            "seed": "${seed}",
            "image_size": [212, 169],
            "world": {"num_images": 4, "seed": 0},
            "source": {"world": "${data.world}", "cache_root": "${paths.cache_dir}/synth"},
        },
    }
    OmegaConf.save(OmegaConf.create(config), run / ".hydra" / "config.yaml")
    OmegaConf.save(
        OmegaConf.create({"hydra": {"runtime": {"choices": {"data": "synthetic_vhi"}}}}), run / ".hydra" / "hydra.yaml"
    )
    return run


def test_eval_takes_the_runs_data_config_with_the_command_lines_data_overrides(tmp_path):
    run = _fake_run(tmp_path)
    cfg = _eval_cfg(tmp_path, run / "checkpoints" / "last.ckpt")
    line = select_data(cfg, ["data.world.num_images=2", "++data.num_workers=0", "split=val"])
    assert line.startswith(f"data: the run's data config ({run / '.hydra' / 'config.yaml'}, data=synthetic_vhi)")
    assert line.endswith("with data.world.num_images=2 ++data.num_workers=0")
    assert OmegaConf.to_container(cfg.data) == {
        "_target_": "run.Data",
        "seed": 3,  # the run's seed, not eval's
        "image_size": [212, 169],
        "world": {"num_images": 2, "seed": 0},
        "source": {"world": {"num_images": 2, "seed": 0}, "cache_root": f"{tmp_path / 'cache'}/synth"},
        "num_workers": 0,
    }


def test_eval_data_group_on_the_command_line_or_no_run_folder_keeps_the_composed_data(tmp_path):
    run = _fake_run(tmp_path)
    composed = {"_target_": "composed.Default", "image_size": [1, 1]}
    cfg = _eval_cfg(tmp_path, run / "checkpoints" / "last.ckpt")
    assert select_data(cfg, ["data=synthetic_vhi"]).startswith("data: data=synthetic_vhi from the command line")
    assert OmegaConf.to_container(cfg.data) == composed
    cfg = _eval_cfg(tmp_path, run / "checkpoints" / "last.ckpt", data_from_run=False)
    assert "data_from_run=false" in select_data(cfg, [])
    assert OmegaConf.to_container(cfg.data) == composed
    alone = tmp_path / "alone" / "x.ckpt"
    alone.parent.mkdir()
    cfg = _eval_cfg(tmp_path, alone)
    assert "no .hydra/config.yaml beside it" in select_data(cfg, [])
    assert OmegaConf.to_container(cfg.data) == composed


def test_eval_names_the_run_config_when_an_override_does_not_apply(tmp_path):
    run = _fake_run(tmp_path)
    cfg = _eval_cfg(tmp_path, run / "checkpoints" / "last.ckpt")
    with pytest.raises(SystemExit, match=r"config\.yaml: its data config with \['data\.no_such_key=1'\]"):
        select_data(cfg, ["data.no_such_key=1"])
    (run / ".hydra" / "config.yaml").write_text("data: [unclosed")
    with pytest.raises(SystemExit, match=r"config\.yaml: unreadable run config"):
        select_data(_eval_cfg(tmp_path, run / "checkpoints" / "last.ckpt"), [])


# -------------------------------------------------------------------------------------- the shared VHI run
@pytest.fixture(scope="module")
def vhi_run(module_tmp_path, body) -> tuple[Path, dict]:
    """``vusnet-train experiment=vhi_smoke`` (2 steps): the run folder and the environment of its commands."""
    from augment.human.asset import default_asset_path

    outputs = module_tmp_path
    env = {**os.environ, "VUSNET_OUTPUTS": str(outputs), "VUSNET_HUMAN_ASSET": str(default_asset_path())}
    env.pop("VUSNET_JOB_ARGV", None)
    run = outputs / "run"
    _run("vusnet.cli.train", ["experiment=vhi_smoke", "logger=none", f"hydra.run.dir={run}"], env)
    return run, env


def _test_images(run: Path) -> list[Path]:
    """The smoke run's test images (its world, in the outputs cache)."""
    world = OmegaConf.load(run / ".hydra" / "config.yaml").data.world
    found = sorted(run.parent.glob("cache/synth/*/test/images/*.jpg"))
    found = [
        p for p in found if json.loads((p.parents[2] / "world.json").read_text())["settings"]["seed"] == world.seed
    ]
    assert found, f"no test images of the run's world under {run.parent / 'cache' / 'synth'}"
    return found


@pytest.mark.slow
def test_predict_of_a_vhi_checkpoint_draws_pairs_and_lists_them(vhi_run, tmp_path):
    from vusnet.visualize import draw_vhi_prediction

    run, _ = vhi_run
    ckpt = run / "checkpoints" / "last.ckpt"
    image = _test_images(run)[0]
    model = load_predictor(_cfg(ckpt, image, tmp_path))
    tensor = _tensor(image)
    pred = infer(model, tensor, "cpu")
    top = pred["vhi"]["scores"].max(1).values
    assert len(top) > 0, "the smoke network paired no boxes"
    pair_thresh = float(top.median())  # about half of the pairs drawn and listed
    cfg = _cfg(ckpt, image, tmp_path / "out")
    cfg.score_thresh, cfg.pair_thresh = 0.1, pair_thresh
    (overlay,) = predict(cfg)
    doc = json.loads((tmp_path / "out" / f"{image.name}.json").read_text())
    assert list(doc) == ["image", "width", "height", "instances", "vhi"]
    assert len(doc["vhi"]) == int((top >= pair_thresh).sum()) > 0
    for d in doc["vhi"]:
        assert set(d) >= VHI_KEYS
        assert d["interaction"] in INTERACTION_LABELS and d["part"] in MOVABLE_PARTS
        assert len(d["person_box"]) == 4 and len(d["vehicle_box"]) == 4
        assert d["score"] >= round(pair_thresh, 4) - 1e-4
        assert d["text"] == f"person {d['person']} {d['interaction']} {d['part']} of vehicle {d['vehicle']}"
    scores = [d["score"] for d in doc["vhi"]]
    assert scores == sorted(scores, reverse=True)
    best = int(top.argmax())
    assert doc["vhi"][0]["person_box"] == [round(float(v), 2) for v in pred["vhi"]["person_boxes"][best]]
    drawn = _png(overlay)
    np.testing.assert_array_equal(drawn, draw_vhi_prediction(tensor, pred, 0.1, pair_thresh))
    # The links are drawn: the same overlay without pairs differs.
    assert (drawn != draw_vhi_prediction(tensor, pred, 0.1, 1.01)).any()


@pytest.mark.slow
def test_predict_of_a_vhi_checkpoint_on_a_folder_of_frames(vhi_run, tmp_path):
    from vusnet.cli.predict import video_frames

    run, _ = vhi_run
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, p in enumerate(_test_images(run)[:2]):
        shutil.copy(p, frames / f"{i:03d}.jpg")
    cfg = _cfg(run / "checkpoints" / "last.ckpt", frames, tmp_path / "out")
    cfg.video, cfg.fps, cfg.pair_thresh = True, 5, 0.0
    (video,) = predict(cfg)
    back, fps = video_frames(video)
    assert len(list(back)) == 2 and fps == pytest.approx(5.0)
    for i in range(2):
        doc = json.loads((tmp_path / "out" / "frames" / f"frame_{i:06d}.json").read_text())
        assert doc["frame"] == i and doc["vhi"], doc.keys()
        assert all(set(d) >= VHI_KEYS for d in doc["vhi"])


@pytest.mark.slow
def test_eval_of_a_vhi_run_without_data_overrides_reproduces_the_run(vhi_run, tmp_path):
    run, env = vhi_run
    ckpt = run / "checkpoints" / "best.ckpt"
    plain = _run("vusnet.cli.eval", [f"ckpt_path={ckpt}", f"hydra.run.dir={tmp_path / 'plain'}"], env)
    assert f"data: the run's data config ({run / '.hydra' / 'config.yaml'}, data=synthetic_vhi)" in plain.stdout
    given = _run("vusnet.cli.eval", [f"ckpt_path={ckpt}", *SMOKE_WORLD, f"hydra.run.dir={tmp_path / 'given'}"], env)
    assert "data: data=synthetic_vhi from the command line" in given.stdout
    metrics = json.loads((tmp_path / "plain" / "metrics.json").read_text())
    assert "test/vhi_gt_det_map" in metrics and metrics["test/vhi_gt_det_map"] is not None
    assert metrics == json.loads((tmp_path / "given" / "metrics.json").read_text())
    # The run tested its best checkpoint on the same data: the same figures (it logged them as float32).
    trained = json.loads((run / "metrics.json").read_text())
    for key, value in metrics.items():
        if value is not None and key in trained:
            assert trained[key] == pytest.approx(value, rel=1e-6, abs=1e-7), key


# ------------------------------------------------------------------------------------------------- resume
class RestoreProbe(L.Callback):
    """Saves, when training starts (after a resume restored its state), the step, the VHI head's weights
    and the optimizer's state to ``path``."""

    def __init__(self, path: str):
        self.path = path

    def on_train_start(self, trainer, pl_module):
        head = {k: v.detach().cpu().clone() for k, v in pl_module.state_dict().items() if _is_vhi_head(k)}
        torch.save(
            {"global_step": trainer.global_step, "head": head, "optimizer": trainer.optimizers[0].state_dict()},
            self.path,
        )


def _is_vhi_head(key: str) -> bool:
    return key.startswith("model.") and not key.startswith("model.detector.")


def _assert_equal_state(a, b, where: str = "") -> None:
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a:
            _assert_equal_state(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_equal_state(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def _resume(run: Path, env: dict, tmp_path: Path, max_steps: int, *overrides: str) -> tuple[int, dict]:
    """``vusnet-train resume=run trainer.max_steps=max_steps``: the newest resumable checkpoint's step, VHI
    head weights and optimizer state are those training starts from. Returns that step and head."""
    from vusnet.checkpoints import newest_resumable

    last, _ = newest_resumable(run / "checkpoints")
    before = torch.load(last, map_location="cpu", weights_only=True)
    step = before["global_step"]
    head = {k: v for k, v in before["state_dict"].items() if _is_vhi_head(k)}
    assert (
        any(k.startswith(("model.interaction_head.", "model.stream_heads.")) for k in head)
        and before["optimizer_states"][0]["state"]
    )
    probe = tmp_path / "probe.pt"
    proc = _run(
        "vusnet.cli.train",
        [
            f"resume={run}",
            f"trainer.max_steps={max_steps}",
            *overrides,
            f"+callbacks.restore_probe._target_={RestoreProbe.__module__}.RestoreProbe",
            f"+callbacks.restore_probe.path={probe}",
        ],
        env,
    )
    assert f"resuming {run} from {last}" in proc.stdout
    seen = torch.load(probe, map_location="cpu", weights_only=True)
    assert seen["global_step"] == step  # the step counter goes on from the checkpoint's
    _assert_equal_state(head, seen["head"], "head")
    _assert_equal_state(before["optimizer_states"][0], seen["optimizer"], "optimizer")
    return step, head


def _assert_went_on(run: Path, step: int, head: dict, max_steps: int) -> None:
    """The resumed run completed at ``max_steps`` with a head trained further from the restored one."""
    status = json.loads((run / "status.json").read_text())
    assert (status["status"], status["resumed_at_step"], status["global_step"]) == ("completed", step, max_steps)
    after = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    assert after["global_step"] == max_steps
    assert any(not torch.equal(head[k], after["state_dict"][k]) for k in head)


class TerminateAfter(L.Callback):
    """Sends this process SIGTERM once ``step`` optimizer steps are done: Lightning stops the fit before the
    next batch and ``vusnet-train`` saves ``last.ckpt`` (:class:`vusnet.checkpoints.SaveOnTerminate`)."""

    def __init__(self, step: int):
        self.step = int(step)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == self.step:
            os.kill(os.getpid(), signal.SIGTERM)


@pytest.mark.slow
def test_resume_of_a_vhi_run_stopped_mid_epoch(vhi_run, tmp_path):
    """Stopped by SIGTERM after 1 of the epoch's 2 steps, resumed to the end of the epoch (its validation
    and epoch checkpoint included)."""
    _, env = vhi_run  # the environment, and the smoke world already built
    run = tmp_path / "run"
    stop = f"+callbacks.stop._target_={TerminateAfter.__module__}.TerminateAfter"
    fit = [
        "experiment=vhi_smoke",
        "logger=none",
        f"hydra.run.dir={run}",
        "++run_test=false",
        stop,
        "+callbacks.stop.step=1",
    ]
    proc = subprocess.run(
        [sys.executable, "-m", "vusnet.cli.train", *fit], cwd=REPO, env=env, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 128 + signal.SIGTERM, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert json.loads((run / "status.json").read_text())["status"] == "interrupted"
    assert sorted(p.name for p in (run / "checkpoints").glob("*.ckpt")) == ["last.ckpt"]
    step, head = _resume(run, env, tmp_path, 2, "~callbacks.stop")
    assert step == 1
    _assert_went_on(run, step, head, 2)
    assert (run / "checkpoints" / "epoch000.ckpt").is_file()  # the epoch ended, with its checkpoint


@pytest.mark.slow
def test_resume_of_a_vhi_run_from_its_epoch_end_goes_on(vhi_run, tmp_path):
    """The shared run ended with its epoch: its newest checkpoint is ``epoch000.ckpt`` (saved at validation
    end, after ``last.ckpt`` of the same step); the run resumes from ``last.ckpt``
    (:func:`vusnet.checkpoints.newest_resumable`) and trains one more step in a second epoch."""
    shared, env = vhi_run
    run = tmp_path / "run"
    shutil.copytree(shared, run)  # resumed in place: a copy (modification times kept), the shared run stays
    from vusnet.checkpoints import newest_resumable

    ckpts = run / "checkpoints"
    assert (ckpts / "epoch000.ckpt").stat().st_mtime > (ckpts / "last.ckpt").stat().st_mtime
    assert newest_resumable(ckpts)[0] == ckpts / "last.ckpt"
    step, head = _resume(run, env, tmp_path, 3, "trainer.max_epochs=2", "++run_test=false")
    assert step == 2
    _assert_went_on(run, step, head, 3)


def test_prediction_json_gives_person_instances_their_keypoints():
    pred = {
        "boxes": torch.tensor([[0.0, 0.0, 10.0, 20.0], [5.0, 5.0, 40.0, 30.0]]),
        "labels": torch.tensor([3, 1]),
        "scores": torch.tensor([0.9, 0.8]),
        "keypoints": torch.stack([torch.tensor([[1.234, 2.0, 1.0]] * 17), torch.zeros(17, 3)]),
        "keypoints_scores": torch.stack([torch.linspace(0, 1.6, 17), torch.zeros(17)]),
    }
    person, car = prediction_json(pred, 0.0)
    assert person["keypoints"] == [1.23, 2.0, 1.0] * 17 and len(person["keypoint_scores"]) == 17
    assert person["keypoint_scores"][-1] == pytest.approx(1.6)
    assert "keypoints" not in car and "keypoint_scores" not in car  # a car has none
    del pred["keypoints"], pred["keypoints_scores"]
    assert "keypoints" not in prediction_json(pred, 0.0)[0]  # a VUS network's person-less output
