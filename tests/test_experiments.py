"""Experiment workflow: every paper-table experiment composes; a sweep with a failing job goes on and
compares; a run killed with SIGKILL resumes exactly; DDP on CPU with 2 processes (gloo).

The end-to-end tests run the real ``vusnet-train`` on ``experiment=tiny`` and share one synthetic world
build (one outputs folder per module).
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import torch
import yaml

from vusnet.paths import CONF_DIR

REPO = Path(__file__).resolve().parents[1]
TRAIN = [sys.executable, "-m", "vusnet.cli.train"]
# Lightning re-runs the command for DDP rank 1: `python -m vusnet.cli.train` keeps it importable as such.
TB_FAST = ["+logger.tensorboard.max_queue=1", "+logger.tensorboard.flush_secs=1"]
# The DDP tests keep only last.ckpt (each checkpoint of the tiny network is ~300 MB).
LAST_CKPT_ONLY = ["~callbacks.epoch_checkpoint", "~callbacks.best_checkpoint"]

PAPER_EXPERIMENTS = {
    "comparison": [
        "cmp_maskrcnn_existing",
        "cmp_maskrcnn_editing",
        "cmp_maskrcnn_ours",
        "cmp_maskrcnn_rendering",
        "cmp_ours_existing",
        "cmp_ours_editing",
        "cmp_ours_rendering",
        "cmp_ours_ours",
    ],
    "structure": ["struct_single_trainable", "struct_single_frozen", "struct_two_frozen"],
    "envmap": ["envmap_off", "envmap_on"],
    "size": [f"size_{k}k" for k in range(5, 45, 5)],
    "ablation": ["abl_vus_data_maskrcnn", "abl_vus_data_vus_net"],
}


# ------------------------------------------------------------------------------------------- configs
def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def test_paper_experiments_compose_with_their_table_rows():
    from omegaconf import OmegaConf

    import vusnet.cli.train  # noqa: F401  (registers ${scaled:...})

    seen = set()
    for table, names in PAPER_EXPERIMENTS.items():
        for name in names:
            cfg = _compose([f"experiment={name}"])
            assert cfg.paper.table == table, name
            seen.add(cfg.paper.row)
            backbones = OmegaConf.select(cfg, "model.model.backbones")
            if name.startswith("cmp_maskrcnn") or name == "abl_vus_data_maskrcnn":
                assert (backbones, cfg.model.model.part_head, cfg.model.model.state_head) == (
                    "single_trainable",
                    False,
                    "none",
                )
            if name.startswith("struct_"):
                assert backbones == name.removeprefix("struct_")
    assert len(seen) == sum(map(len, PAPER_EXPERIMENTS.values()))
    assert _compose(["experiment=envmap_off"]).augment.edit.envmap == "none"
    assert _compose(["experiment=cmp_ours_existing"]).augment.edit is None
    assert _compose(["experiment=cmp_ours_rendering"]).data.train._target_ != _compose([]).data.train._target_
    # Training-set sizes: the paper's 5K..40K times size_factor.
    assert _compose(["experiment=size_25k"]).data.world.num_images == 250
    assert _compose(["experiment=size_40k", "size_factor=0.1"]).data.world.num_images == 4000
    if (CONF_DIR / "augment" / "vus_vhi.yaml").is_file():
        vhi = [p.stem for p in (CONF_DIR / "experiment").glob("abl_vus_vhi_*.yaml")]
        assert vhi, "augment=vus_vhi exists: the VUS+VHI ablation rows are expected"
        for name in vhi:
            assert _compose([f"experiment={name}"]).paper.table == "ablation"


def test_launcher_configs_compose():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["hydra/launcher=local_parallel"], return_hydra_config=True)
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher")
    assert cfg.hydra.callbacks.sweep_summary._target_ == "vusnet.cli.train.SweepSummary"
    for name in ("slurm", "search"):
        group = "launcher" if name == "slurm" else "sweeper"
        assert (CONF_DIR / "hydra" / group / f"{name}.yaml").is_file()


# ---------------------------------------------------------------------------------- exact resume (toy)
class _KeyDataset(torch.utils.data.Dataset):
    """Items are their own ``(epoch, index)`` keys, so the stream a fit sees can be checked."""

    def __len__(self):
        return 6

    def __getitem__(self, key):
        epoch, index = key
        return torch.tensor([float(epoch), float(index)]), {"key": (int(epoch), int(index))}


class _Crash(Exception):
    pass


def _toy_fit(tmp: Path, max_steps: int, crash_at: int | None = None, ckpt: Path | None = None):
    import lightning as L

    from datamodules.datamodule import VUSDataModule
    from vusnet.lit.module import VUSLitModule

    class Toy(L.LightningModule):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(2))
            self.seen: list = []

        def training_step(self, batch, batch_idx):
            x, targets = batch
            self.seen.append(([t["key"] for t in targets], float(torch.rand(()))))  # draws the global RNG
            return ((torch.stack(x) - self.w) ** 2).mean()

        def configure_optimizers(self):
            opt = torch.optim.SGD(self.parameters(), lr=0.1, momentum=0.9)
            return [opt], [torch.optim.lr_scheduler.StepLR(opt, 1, 0.5)]

        # The RNG hooks of the real module.
        on_save_checkpoint = VUSLitModule.on_save_checkpoint
        on_load_checkpoint = VUSLitModule.on_load_checkpoint
        on_train_start = VUSLitModule.on_train_start

    class CrashAt(L.Callback):
        def on_train_batch_start(self, trainer, *args):
            if crash_at is not None and trainer.global_step == crash_at:
                raise _Crash

    L.seed_everything(0)
    dm = VUSDataModule(train=_KeyDataset, batch_size=2, seed=3)
    model = Toy()
    ckpt_cb = L.pytorch.callbacks.ModelCheckpoint(dirpath=tmp, every_n_train_steps=1, save_top_k=0, save_last=True)
    trainer = L.Trainer(
        max_steps=max_steps,
        accelerator="cpu",
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[CrashAt(), ckpt_cb],
        use_distributed_sampler=False,
    )
    with contextlib.suppress(_Crash):
        trainer.fit(model, datamodule=dm, ckpt_path=str(ckpt) if ckpt else None)
    return model.seen, trainer, model


@pytest.mark.parametrize("crash_at", [4, 3])  # mid-epoch (3 batches an epoch), and at an epoch's end
def test_resume_continues_the_sample_stream_and_random_state(tmp_path, crash_at):
    full, _, ref = _toy_fit(tmp_path / "full", max_steps=8)
    before, _, _ = _toy_fit(tmp_path / "killed", max_steps=8, crash_at=crash_at)
    assert len(before) == crash_at
    after, trainer, resumed = _toy_fit(tmp_path / "killed", max_steps=8, ckpt=tmp_path / "killed" / "last.ckpt")
    assert trainer.global_step == 8
    # The same (epoch, index) batches in the same order, the same random draws, the same weights.
    assert before + after == full
    assert torch.equal(resumed.w, ref.w)


# ----------------------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def outputs(module_tmp_path):
    return module_tmp_path


def _env(outputs: Path) -> dict:
    env = dict(os.environ, VUSNET_OUTPUTS=str(outputs), PYTHONUNBUFFERED="1")
    env.pop("VUSNET_JOB_ARGV", None)
    return env


def _train(outputs: Path, args: list[str], timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*TRAIN, *args], cwd=REPO, env=_env(outputs), capture_output=True, text=True, timeout=timeout)


def _all_scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar tag's (step, value) events as TensorBoard shows them (purged events dropped)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tensorboard"), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def _scalars(run_dir: Path, tag: str) -> list[tuple[int, float]]:
    return _all_scalars(run_dir)[tag]


@pytest.fixture(scope="module")
def sweep(outputs):
    """A 2-job sweep on the tiny experiment whose second job fails (an unknown backbone)."""
    proc = _train(outputs, ["-m", "experiment=tiny", "model.model.backbone=mobilenet_v3,no_such_net", *TB_FAST])
    dirs = sorted((outputs / "multirun").glob("*/*"))
    assert len(dirs) == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    return dirs[0], proc


@pytest.mark.slow
def test_sweep_records_the_failed_job_and_goes_on(sweep):
    sweep_dir, proc = sweep
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "0: completed" in proc.stdout and "1: failed" in proc.stdout
    ok, bad = sweep_dir / "0", sweep_dir / "1"
    assert json.loads((ok / "status.json").read_text())["status"] == "completed"
    metrics = json.loads((ok / "metrics.json").read_text())
    assert {"test/bbox_max_iou", "test/segm_map", "val/segm_map"} <= set(metrics)
    status = json.loads((bad / "status.json").read_text())
    assert status["status"] == "failed" and "no_such_net" in status["error"]
    assert status["error"].startswith("ValueError")
    assert not (bad / "metrics.json").exists()
    assert "no_such_net" in (bad / "train.log").read_text()
    assert [s for s, _ in _scalars(ok, "train/loss_step")] == [0, 1, 2, 3]


@pytest.mark.slow
def test_compare_on_the_sweep(sweep, capsys):
    from vusnet.cli.compare import compare

    sweep_dir, _ = sweep
    text = compare([str(sweep_dir), "--table", "comparison"])
    lines = text.splitlines()
    assert lines[0] == "| Methods | 2D Det. (IoU) | Ins. Seg. (IoU) |"
    metrics = json.loads((sweep_dir / "0" / "metrics.json").read_text())
    assert lines[2] == (
        f"| tiny (model.model.backbone=mobilenet_v3) | {metrics['test/bbox_max_iou']:.3f} | "
        f"{metrics['test/segm_max_iou']:.3f} |"
    )
    assert lines[3] == "| tiny (model.model.backbone=no_such_net) | failed | failed |"
    out = capsys.readouterr().out
    assert "overrides that differ" in out and "model.model.backbone=no_such_net" in out
    assert "ValueError: model.backbone" in out
    rows = list(csv.reader((sweep_dir / "compare.csv").open()))
    assert rows[1][-2:] == ["completed", str(sweep_dir / "0")] and rows[2][-2] == "failed"
    assert (sweep_dir / "compare.png").stat().st_size > 5000


@pytest.mark.slow
def test_resume_after_sigkill_continues_the_steps_exactly(outputs, sweep):
    """Kill a real run with SIGKILL once a step checkpoint exists, resume it: the step count goes on, no
    TensorBoard step repeats, and the losses after the resume are those of the sweep's uninterrupted job
    with the same settings."""
    args = [
        "experiment=tiny",
        "model.model.backbone=mobilenet_v3",
        *TB_FAST,
        "hydra.run.dir=${paths.output_root}/killed",
    ]
    run_dir = outputs / "killed"
    proc = subprocess.Popen(
        [*TRAIN, *args], cwd=REPO, env=_env(outputs), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    last = run_dir / "checkpoints" / "last.ckpt"
    deadline = time.time() + 240
    killed_at = None
    while time.time() < deadline and proc.poll() is None:
        if last.is_file():
            try:
                step = torch.load(last, map_location="cpu", weights_only=True, mmap=True)["global_step"]
            except Exception:  # noqa: BLE001 - being written
                step = None
            if step in (1, 3):  # mid-epoch (2 batches an epoch)
                os.kill(proc.pid, signal.SIGKILL)
                killed_at = step
                break
        time.sleep(0.05)
    proc.wait(timeout=30)
    assert killed_at is not None, f"no step checkpoint before the run ended: {proc.stderr.read()[-3000:]}"
    assert proc.returncode == -signal.SIGKILL
    assert json.loads((run_dir / "status.json").read_text())["status"] == "running"
    step = torch.load(last, map_location="cpu", weights_only=True, mmap=True)["global_step"]
    assert step >= killed_at

    resumed = _train(outputs, [f"resume={run_dir}"])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"resuming {run_dir}" in resumed.stdout
    status = json.loads((run_dir / "status.json").read_text())
    assert status["status"] == "completed" and status["resumed_at_step"] == step and status["global_step"] == 4
    assert torch.load(last, map_location="cpu", weights_only=True, mmap=True)["global_step"] == 4
    # The resumed run's own overrides are kept in .hydra/overrides.yaml (compare names runs by them).
    assert "experiment=tiny" in yaml.safe_load((run_dir / ".hydra" / "overrides.yaml").read_text())

    got, ref = _all_scalars(run_dir), _all_scalars(sweep[0] / "0")
    assert set(got) == set(ref)
    for tag in ref:
        steps, ref_steps = [s for s, _ in got[tag]], [s for s, _ in ref[tag]]
        # From the checkpoint on, every tag has the uninterrupted run's steps; before it, what the killed
        # process had flushed; never a step more often than in the uninterrupted run.
        assert [s for s in steps if s >= step] == [s for s in ref_steps if s >= step], tag
        assert not Counter(steps) - Counter(ref_steps), (tag, steps, ref_steps)
    losses = got["train/loss_step"]
    assert [s for s, _ in losses][-(4 - step) :] == list(range(step, 4))
    reference = dict(ref["train/loss_step"])
    for s, v in losses:  # the same batches, random draws and weights: the same losses
        assert v == pytest.approx(reference[s], rel=1e-5, abs=1e-6), (s, v, reference[s])


@pytest.mark.slow
def test_ddp_two_processes_on_cpu(outputs):
    run_dir = outputs / "ddp"
    proc = _train(
        outputs,
        [
            "experiment=tiny",
            "trainer=ddp",
            "trainer.accelerator=cpu",
            "trainer.devices=2",
            "trainer.max_steps=2",
            "hydra.run.dir=${paths.output_root}/ddp",
            *LAST_CKPT_ONLY,
        ],
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    log = proc.stdout + proc.stderr
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in log
    # One folder for both ranks: rank 1 logs next to rank 0 and writes no config or TensorBoard of its own.
    assert (run_dir / "train_ddp_process_1.log").is_file()
    assert not (outputs / "runs").exists()
    assert json.loads((run_dir / "status.json").read_text())["status"] == "completed"
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert "test/segm_map" in metrics
    # 4 images / 2 ranks / batch 2 = 1 batch an epoch per rank: 2 steps = 2 epochs.
    assert [s for s, _ in _scalars(run_dir, "train/loss_step")] == [0, 1]
    assert torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True, mmap=True)["epoch"] == 1


@pytest.mark.slow
def test_ddp_jobs_of_a_sweep_share_their_job_folder(outputs):
    """Two DDP jobs in one sweep process: each job's ranks use that job's own overrides and folder (not the
    whole sweep again), and the second job starts its own process group."""
    proc = _train(
        outputs,
        [
            "-m",
            "experiment=tiny",
            "trainer=ddp",
            "trainer.accelerator=cpu",
            "trainer.devices=2",
            "trainer.max_steps=1",
            "seed=0,1",
            f"hydra.sweep.dir={outputs / 'ddp_sweep'}",
            *LAST_CKPT_ONLY,
        ],
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    sweep_dir = outputs / "ddp_sweep"
    assert sorted(p.name for p in sweep_dir.iterdir() if p.is_dir()) == ["0", "1"]
    for job, seed in (("0", 0), ("1", 1)):
        assert json.loads((sweep_dir / job / "status.json").read_text())["status"] == "completed"
        rank1 = (sweep_dir / job / "train_ddp_process_1.log").read_text()
        assert f"[rank: 1] Seed set to {seed}" in rank1
    assert not (outputs / "runs").exists()


def test_crop_head_experiment_builds_the_cpu_default_with_the_crop_head_and_its_memory():
    """``experiment=crop_head`` changes only the multi-task branch of ``make train``'s network: the crop
    head with its memory is built, the rest of the configuration is the default's."""
    import warnings

    from omegaconf import OmegaConf

    import vusnet.cli.train  # noqa: F401  (registers the resolvers)
    from vusnet.models import VUSMaskRCNN

    default, crop = _compose([]), _compose(["experiment=crop_head"])
    changed = {"crop_head", "crop_rois", "crop_memory", "crop_memory_batch", "state_on", "state_pos_weight"}
    changed.add("part_pos_weight")
    for key, value in OmegaConf.to_container(default.model.model).items():
        if key not in changed:
            assert crop.model.model[key] == value, key
    assert OmegaConf.to_container(crop.data) == OmegaConf.to_container(default.data)
    args = {k: v for k, v in OmegaConf.to_container(crop.model.model, resolve=True).items() if k != "_target_"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = VUSMaskRCNN(**args)
    heads = net.roi_heads
    assert heads.crop_head is not None and heads.crop_memory is not None and heads.crop_memory.size == 1024
    assert heads.state_head is None and heads.state_on == "uncommon"
