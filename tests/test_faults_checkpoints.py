"""One checkpoint loader (weights_only, clear errors), atomic checkpoint writes on a full disk, resume
falling back to the newest checkpoint that loads."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest
import torch

from augment.io import DiskFullError
from tests.faults import fill, small_disk
from tests.toy_lightning import toy_fit
from vusnet.checkpoints import RESUME_KEYS, CheckpointError, newest_resumable, read_checkpoint


class _Code:  # a pickled object of this class would run code on load
    pass


def _assert_clear(exc: CheckpointError, path: Path, reason: str) -> None:
    msg = str(exc)
    assert msg.startswith(f"{path}: not a readable vusnet checkpoint ("), msg
    assert reason in msg, msg
    assert "weights_only" not in msg and "False" not in msg


def test_damaged_checkpoints_give_one_clear_message(tmp_path):
    good = tmp_path / "good.ckpt"
    torch.save({"state_dict": {"w": torch.ones(3)}, "epoch": 1}, good)
    data = good.read_bytes()
    cases = {
        "truncated.ckpt": (data[: len(data) // 2], "truncated or corrupt archive"),
        "empty.ckpt": (b"", "empty"),
        "garbage.ckpt": (b"this is not a checkpoint" * 20, "truncated or corrupt"),
    }
    for name, (content, reason) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(CheckpointError) as ei:
            read_checkpoint(tmp_path / name)
        _assert_clear(ei.value, tmp_path / name, reason)
    code = tmp_path / "code.ckpt"
    torch.save({"state_dict": {}, "obj": _Code()}, code)
    with pytest.raises(CheckpointError) as ei:
        read_checkpoint(code)
    _assert_clear(ei.value, code, "_Code object; only tensors and plain values are loaded")
    with pytest.raises(CheckpointError) as ei:
        read_checkpoint(tmp_path / "missing.ckpt")
    _assert_clear(ei.value, tmp_path / "missing.ckpt", "no such file")
    with pytest.raises(CheckpointError, match=r"no 'optimizer_states', 'loops', 'global_step'"):
        read_checkpoint(good, require=RESUME_KEYS)
    assert read_checkpoint(good)["epoch"] == 1


def test_full_disk_keeps_the_previous_last_ckpt(tmp_path):
    with small_disk(tmp_path, "4m") as disk:
        ckpt_dir = disk / "checkpoints"
        toy_fit(ckpt_dir, max_steps=2)
        before = read_checkpoint(ckpt_dir / "last.ckpt", require=RESUME_KEYS)
        assert before["global_step"] == 2
        fill(disk, leave=0)
        with pytest.raises(DiskFullError) as ei:
            toy_fit(ckpt_dir, max_steps=3)
        assert str(ckpt_dir / "last.ckpt") in str(ei.value) and "bytes are free" in str(ei.value)
        after = read_checkpoint(ckpt_dir / "last.ckpt", require=RESUME_KEYS)
        assert after["global_step"] == 2  # the complete old checkpoint, not a truncated new one
        torch.testing.assert_close(after["state_dict"], before["state_dict"])
        assert sorted(p.name for p in ckpt_dir.iterdir()) == ["last.ckpt"]


def _resumable_run(tmp_path) -> Path:
    run = tmp_path / "run"
    ckpt_dir = run / "checkpoints"
    toy_fit(ckpt_dir, max_steps=2)
    os.replace(ckpt_dir / "last.ckpt", ckpt_dir / "epoch000.ckpt")
    toy_fit(ckpt_dir, max_steps=3)
    old = time.time() - 100
    os.utime(ckpt_dir / "epoch000.ckpt", (old, old))
    return run


def test_newest_resumable_skips_corrupt_and_weights_only(tmp_path):
    run = _resumable_run(tmp_path)
    ckpt_dir = run / "checkpoints"
    assert newest_resumable(ckpt_dir) == (ckpt_dir / "last.ckpt", [])
    data = (ckpt_dir / "last.ckpt").read_bytes()
    (ckpt_dir / "last.ckpt").write_bytes(data[:4096])  # what a full disk used to leave
    torch.save({"state_dict": {}}, ckpt_dir / "best.ckpt")  # weights only: not resumable
    chosen, skipped = newest_resumable(ckpt_dir)
    assert chosen == ckpt_dir / "epoch000.ckpt"
    reasons = dict(skipped)
    assert set(reasons) == {ckpt_dir / "last.ckpt", ckpt_dir / "best.ckpt"}
    assert "truncated" in reasons[ckpt_dir / "last.ckpt"]
    assert "'optimizer_states'" in reasons[ckpt_dir / "best.ckpt"]
    assert read_checkpoint(chosen, require=RESUME_KEYS)["global_step"] == 2


def _run_folder(run: Path, status: str = "completed") -> None:
    (run / ".hydra").mkdir(parents=True, exist_ok=True)
    (run / ".hydra" / "config.yaml").write_text("seed: 0\ntrainer:\n  max_epochs: 1\n")
    (run / ".hydra" / "overrides.yaml").write_text("- seed=0\n")
    (run / "status.json").write_text(json.dumps({"status": status, "global_step": 3}))


def test_resume_falls_back_and_names_skipped(tmp_path, capsys):
    from vusnet.cli.train import resume_argv

    run = _resumable_run(tmp_path)
    _run_folder(run)
    last = run / "checkpoints" / "last.ckpt"
    last.write_bytes(last.read_bytes()[:1000])
    argv = resume_argv([f"resume={run}", "trainer.max_epochs=2"])
    out = capsys.readouterr().out
    assert f"++ckpt_path={run.resolve() / 'checkpoints' / 'epoch000.ckpt'}" in argv
    assert f"skipping {run.resolve() / 'checkpoints' / 'last.ckpt'}: not a readable vusnet checkpoint" in out
    assert "override trainer.max_epochs: 1 -> 2" in out


def test_resume_with_no_readable_checkpoint_leaves_a_completed_run_completed(tmp_path, capsys):
    from vusnet.cli.train import resume_argv

    run = tmp_path / "run"
    _run_folder(run)
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "last.ckpt").write_bytes(b"\0" * 100)
    with pytest.raises(SystemExit) as ei:
        resume_argv([f"resume={run}"])
    assert "no checkpoint" in str(ei.value) and "1 unreadable" in str(ei.value)
    assert "last.ckpt: not a readable vusnet checkpoint" in capsys.readouterr().out
    assert json.loads((run / "status.json").read_text())["status"] == "completed"


def test_weight_init_and_train_ckpt_path_use_the_loader(tmp_path):
    from vusnet.cli.train import _checkpoint_step

    bad = tmp_path / "w.pt"
    bad.write_bytes(b"PK\x03\x04 cut")
    with pytest.raises(CheckpointError) as ei:
        _checkpoint_step(bad)
    _assert_clear(ei.value, bad, "truncated")
    from vusnet.models.init import load_state_dict_file

    with pytest.raises(CheckpointError) as ei:
        load_state_dict_file(bad)
    _assert_clear(ei.value, bad, "truncated")


def test_disk_budget_keeps_the_newest_epochs_and_a_weights_only_best(tmp_path):
    """The default callbacks (conf/callbacks/default.yaml) on a 4-epoch toy fit: epoch checkpoints are
    rotated to the newest 2, best.ckpt holds weights only, last.ckpt is the one to resume from."""
    import lightning as L
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from tests.toy_lightning import ToyModule
    from vusnet.checkpoints import AtomicCheckpointIO
    from vusnet.paths import CONF_DIR

    cfg = OmegaConf.load(CONF_DIR / "callbacks" / "default.yaml")
    cfg = OmegaConf.merge(
        {"paths": {"output_dir": str(tmp_path)}, "optimized_metric": "val/score"}, {"callbacks": cfg}
    ).callbacks
    callbacks = [instantiate(c) for name, c in cfg.items() if name != "lr_monitor"]

    class Scored(ToyModule):
        def validation_step(self, batch, index):
            self.log("val/score", float(self.current_epoch == 1))  # best at epoch 1

    torch.manual_seed(0)
    data = torch.utils.data.DataLoader(torch.randn(8, 4), batch_size=2)
    trainer = L.Trainer(
        max_epochs=4,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        plugins=[AtomicCheckpointIO()],
        callbacks=callbacks,
    )
    trainer.fit(Scored(), data, data)
    ckpt_dir = tmp_path / "checkpoints"
    assert sorted(p.name for p in ckpt_dir.iterdir()) == ["best.ckpt", "epoch002.ckpt", "epoch003.ckpt", "last.ckpt"]
    best = read_checkpoint(ckpt_dir / "best.ckpt")
    assert best["epoch"] == 1 and "optimizer_states" not in best
    full = read_checkpoint(ckpt_dir / "epoch003.ckpt", require=RESUME_KEYS)
    sizes = {p.name: p.stat().st_size for p in ckpt_dir.iterdir()}
    assert sizes["best.ckpt"] < sizes["epoch003.ckpt"]
    assert full["epoch"] == 3
    assert newest_resumable(ckpt_dir)[0] in (ckpt_dir / "last.ckpt", ckpt_dir / "epoch003.ckpt")


def test_status_json_on_a_full_disk_keeps_the_previous_status(tmp_path):
    from vusnet.cli.train import write_status

    with small_disk(tmp_path, "256k") as disk:
        write_status(disk, "running", pid=1)
        fill(disk, leave=0)
        with pytest.raises(DiskFullError, match=r"status\.json: no space left on device"):
            write_status(disk, "completed", traceback="x" * 300_000)
        assert json.loads((disk / "status.json").read_text())["status"] == "running"
    cut = tmp_path / "run"
    cut.mkdir()
    (cut / "status.json").write_text('{"status": "running", "pid": 1' + " " * 4000)  # cut at 4096 bytes
    write_status(cut, "interrupted")
    assert json.loads((cut / "status.json").read_text())["status"] == "interrupted"


def test_newest_resumable_takes_last_ckpt_of_the_same_step(tmp_path):
    # An epoch checkpoint written after last.ckpt at the same step (validation end after the step save):
    # last.ckpt is resumed. At a later step the epoch checkpoint wins as the newest.
    ckpt_dir = tmp_path / "checkpoints"
    toy_fit(ckpt_dir, max_steps=2)
    shutil.copy(ckpt_dir / "last.ckpt", ckpt_dir / "epoch000.ckpt")
    old = time.time() - 100
    os.utime(ckpt_dir / "last.ckpt", (old, old))
    assert newest_resumable(ckpt_dir) == (ckpt_dir / "last.ckpt", [])
    toy_fit(ckpt_dir, max_steps=3)  # last.ckpt now at step 3
    os.replace(ckpt_dir / "last.ckpt", ckpt_dir / "epoch001.ckpt")
    shutil.copy(ckpt_dir / "epoch000.ckpt", ckpt_dir / "last.ckpt")  # step 2
    os.utime(ckpt_dir / "last.ckpt", (old, old))
    assert newest_resumable(ckpt_dir) == (ckpt_dir / "epoch001.ckpt", [])


def test_the_test_split_is_evaluated_on_the_best_checkpoint_not_the_newest_epoch():
    from types import SimpleNamespace

    from vusnet.cli.train import best_checkpoint_path

    step = SimpleNamespace(monitor=None, best_model_path="")
    epochs = SimpleNamespace(monitor="epoch", best_model_path="run/checkpoints/epoch002.ckpt")
    best = SimpleNamespace(monitor="val/segm_map", best_model_path="run/checkpoints/best.ckpt")
    assert best_checkpoint_path([step, epochs, best], "val/segm_map") == "run/checkpoints/best.ckpt"
    # No checkpoint by the optimised metric (none saved yet, or no such callback): the fit's end weights.
    unsaved = SimpleNamespace(monitor="val/segm_map", best_model_path="")
    assert best_checkpoint_path([step, epochs, unsaved], "val/segm_map") == ""
    assert best_checkpoint_path([step, epochs], "val/segm_map") == ""
    assert best_checkpoint_path([step, epochs, best], None) == ""
