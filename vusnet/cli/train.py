"""``vusnet-train``: fit (and test) a model on a Hydra-composed configuration (conf/train.yaml).

    vusnet-train                                   # the CPU-sized default on the built-in synthetic world
    vusnet-train experiment=smoke                  # a 2-step fit + eval on a tiny world
    vusnet-train -m experiment=cmp_ours_ours,cmp_maskrcnn_ours    # a sweep: outputs/multirun/<date>/<time>/<job>
    vusnet-train -m hydra/launcher=local_parallel experiment=struct_single_frozen,struct_two_frozen
    vusnet-train resume=outputs/runs/2026-12-12/10-00-00 trainer.max_epochs=20
    vusnet-train trainer=ddp trainer.devices=4     # DDP: every rank shares the run folder

``train(cfg)`` instantiates data, model, callbacks, loggers and trainer, fits, tests and returns the
metrics (so a sweeper can optimise ``optimized_metric``). Each run folder gets ``status.json``
(running / completed / failed with the error / interrupted) and, when it completes, ``metrics.json``.
In a sweep a failing job is logged and recorded as failed and the sweep goes on; the sweep ends with a
summary and exit status 1 when any job failed.

``resume=<run dir>`` continues a run in place: its own saved config with new overrides applied (and
printed), its last checkpoint (optimizer, LR schedulers, epoch, step, the training loader's place in the
epoch, random states) and its TensorBoard run, from which events the killed process logged after that
checkpoint are purged, so no step appears twice.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import socket
import sys
import time
import traceback
from pathlib import Path

import hydra
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from augment.io import write_json, write_text
from vusnet.cli.extras import instantiate_loggers, print_config
from vusnet.config_checks import check_train_config
from vusnet.paths import CONF_DIR
from vusnet.signals import Terminated, handled, reset_deferral

log = logging.getLogger(__name__)

# ${scaled:N,f}: N times f rounded, at least 1 (training-set sizes of the paper scaled to a budget).
OmegaConf.register_new_resolver("scaled", lambda n, f: max(1, int(round(float(n) * float(f)))), replace=True)


#: Metrics printed at the end of a run (all of them are in metrics.json).
HEADLINE_METRICS = (
    "bbox_map",
    "segm_map",
    "part_map",
    "state_match",
    "state_match_all_closed",
    "state_f1",
    "bbox_max_iou",
    "segm_max_iou",
    "bbox_map_car_uncommon",
    "segm_map_car_uncommon",
)


#: Per-run status file (``running`` | ``completed`` | ``failed`` | ``interrupted``), read by vusnet-compare.
STATUS_FILE = "status.json"
#: Environment variables passed to processes this one starts (DDP ranks) or that it was started by.
ENV_JOB_ARGV = "VUSNET_JOB_ARGV"  # the Hydra command line of this job, for DDP ranks of a sweep job
ENV_RESUMED_OVERRIDES = "VUSNET_RESUMED_OVERRIDES"  # the overrides of the run being resumed


def _global_rank() -> int:
    from lightning.pytorch.utilities import rank_zero_only

    return int(getattr(rank_zero_only, "rank", 0) or 0)


def write_status(run_dir: Path, status: str, **fields) -> None:
    """Write ``status.json`` in a run folder (rank zero only, atomically), keeping the fields written
    earlier; an unreadable old file (e.g. cut short by a full disk) is replaced."""
    if _global_rank() != 0:
        return
    from augment.io import write_json

    path = Path(run_dir) / STATUS_FILE
    old = {}
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            log.warning("%s: unreadable (%s); writing a new one", path, e)
        if not isinstance(old, dict):
            old = {}
    old.update(fields, status=status, updated=time.strftime("%Y-%m-%d %H:%M:%S"))
    write_json(path, old, indent=2, default=str)


def _read_status(run_dir: Path) -> dict:
    """``status.json`` of a run folder, ``{}`` when absent or unreadable."""
    try:
        st = json.loads((Path(run_dir) / STATUS_FILE).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return st if isinstance(st, dict) else {}


def _in_multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def _export_job_argv(output_dir: Path) -> None:
    """Give DDP ranks started by Lightning (which re-runs this command) the command line of this one job.

    Lightning re-runs ``sys.argv`` plus ``hydra.run.dir``; in a sweep that would start the whole sweep again
    in every rank, so the ranks read this job's own overrides and folder from the environment instead.
    """
    from hydra.core.hydra_config import HydraConfig

    if not _in_multirun():
        return
    hc = HydraConfig.get()
    skip = (
        "hydra.run.",
        "hydra.sweep.",
        "hydra.mode",
        "hydra.job.num",
        "hydra.job.id",
        "hydra/launcher",
        "hydra/sweeper",
        "hydra.launcher.",
        "hydra.sweeper.",
    )
    argv = [a for a in sys.argv[1:] if a.startswith(("--config-path", "--config-name", "--config-dir", "-cp", "-cn"))]
    argv += list(hc.overrides.task) + [o for o in hc.overrides.hydra if not o.startswith(skip)]
    argv.append(f"hydra.run.dir={output_dir}")
    os.environ[ENV_JOB_ARGV] = json.dumps(argv)


def _instantiate_all(group: DictConfig | None) -> list:
    from hydra.utils import instantiate

    if not group:
        return []
    return [instantiate(c) for c in group.values() if c is not None and "_target_" in c]


def _checkpoint_step(ckpt_path: Path) -> int:
    """The ``global_step`` of a checkpoint to continue from (checked by :func:`vusnet.checkpoints.read_checkpoint`)."""
    from vusnet.checkpoints import RESUME_KEYS, read_checkpoint

    return int(read_checkpoint(ckpt_path, require=RESUME_KEYS)["global_step"])


def _flat_metrics(metrics: dict) -> dict[str, float]:
    out = {}
    for k, v in metrics.items():
        try:
            f = float(v)
        except (TypeError, ValueError):
            continue
        out[k] = f if math.isfinite(f) else None
    return out


def best_checkpoint_path(callbacks: list, optimized_metric: str | None) -> str:
    """The checkpoint the test split is evaluated on: the one a ``ModelCheckpoint`` monitoring
    ``optimized_metric`` kept (``best.ckpt``), or "" when none did (then the weights at the end of the fit).
    The epoch checkpoints also have a monitor (``epoch``: the newest N are kept) and are not the best."""
    for c in callbacks:
        if optimized_metric and getattr(c, "monitor", None) == optimized_metric and getattr(c, "best_model_path", ""):
            return str(c.best_model_path)
    return ""


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit, optionally test, write ``metrics.json`` in the run folder; return the metrics."""
    import lightning as L
    from hydra.utils import instantiate
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from vusnet.checkpoints import AtomicCheckpointIO, SaveOnTerminate

    check_train_config(cfg)
    if _global_rank() == 0:
        print_config(cfg)
    L.seed_everything(cfg.seed, workers=True)
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = cfg.get("ckpt_path")
    step = 0
    if ckpt_path:
        ckpt_path = Path(ckpt_path)
        step = _checkpoint_step(ckpt_path)
        if "tensorboard" in (cfg.get("logger") or {}):
            # The first step after the checkpoint is logged as step `global_step`: events the run we
            # continue logged from there on are purged, so no step repeats.
            OmegaConf.set_struct(cfg, False)
            cfg.logger.tensorboard.purge_step = step
            OmegaConf.set_struct(cfg, True)
    write_status(
        output_dir,
        "running",
        pid=os.getpid(),
        host=socket.gethostname(),
        started=time.strftime("%Y-%m-%d %H:%M:%S"),
        resumed_from=str(ckpt_path) if ckpt_path else None,
        resumed_at_step=step if ckpt_path else None,
        tags=list(cfg.get("tags") or []),
    )
    _export_job_argv(output_dir)

    log.info("data: %s", cfg.data.get("_target_"))
    datamodule = instantiate(cfg.data)
    model = instantiate(cfg.model)
    callbacks = _instantiate_all(cfg.get("callbacks"))
    loggers = instantiate_loggers(cfg.get("logger"))
    if not loggers:  # logger=none, debug=...: Lightning refuses a learning-rate monitor without a logger
        callbacks = [c for c in callbacks if not isinstance(c, L.pytorch.callbacks.LearningRateMonitor)]
    ckpt_dir = next((Path(c.dirpath) for c in callbacks if getattr(c, "dirpath", None)), output_dir / "checkpoints")
    on_terminate = SaveOnTerminate(ckpt_dir)
    plugins = list(cfg.trainer.get("plugins") or []) + [AtomicCheckpointIO()]
    trainer = instantiate(cfg.trainer, callbacks=[*callbacks, on_terminate], logger=loggers or False, plugins=plugins)

    try:
        trainer.fit(model, datamodule=datamodule, ckpt_path=str(ckpt_path) if ckpt_path else None)
    except SIGTERMException:
        saved = on_terminate.saved
        write_status(output_dir, "interrupted", checkpoint=str(saved) if saved else None)
        log.warning("stopped by a signal at step %d; %s", trainer.global_step, f"saved {saved}" if saved else "")
        raise Terminated(signal.SIGTERM) from None
    finally:
        reset_deferral()
    metrics = _flat_metrics(trainer.callback_metrics)
    if cfg.get("run_test", True) and datamodule.factories.get("test") is not None:
        best = best_checkpoint_path(callbacks, cfg.get("optimized_metric"))
        if not best:
            log.warning(
                "test: no checkpoint by %s; testing the weights at the end of the fit", cfg.get("optimized_metric")
            )
        test_metrics = trainer.test(model, datamodule=datamodule, ckpt_path=best or None)
        for d in test_metrics:
            metrics.update(_flat_metrics(d))
    if trainer.is_global_zero:
        write_json(output_dir / "metrics.json", metrics, indent=2, sort_keys=True)
        write_status(output_dir, "completed", global_step=int(trainer.global_step), epoch=int(trainer.current_epoch))
        print(f"\nrun folder:   {output_dir}")
        print(f"checkpoints:  {ckpt_dir}")
        for lg in loggers:
            if type(lg).__name__ == "TensorBoardLogger":
                print(f"tensorboard:  tensorboard --logdir {lg.log_dir}")
            else:
                print(f"{type(lg).__name__ + ':':13s} {lg.log_dir or lg.save_dir}")
        print(f"metrics:      {output_dir / 'metrics.json'}")
        shown = {k: v for k, v in metrics.items() if k.split("/", 1)[-1] in HEADLINE_METRICS}
        for k in sorted(shown):
            print(f"  {k:32s} {shown[k]:.4f}" if shown[k] is not None else f"  {k:32s} missing")
    return metrics


def optimized_value(cfg: DictConfig, metrics: dict | None) -> float | None:
    """The value of ``optimized_metric`` for a sweeper; NaN when it is missing (Optuna records the trial
    as failed and goes on), None when no metric is optimised."""
    name = cfg.get("optimized_metric")
    if not name:
        return None
    if metrics is None:
        return float("nan")
    if name not in metrics or metrics[name] is None:
        log.warning("optimized_metric %s was not logged; available: %s", name, sorted(metrics))
        return float("nan")
    return metrics[name]


def _record_resumed_overrides() -> None:
    """After a resume, ``.hydra/overrides.yaml`` lists the run's original overrides and the new ones."""
    from hydra.core.hydra_config import HydraConfig

    original = os.environ.pop(ENV_RESUMED_OVERRIDES, None)
    if original is None or not HydraConfig.initialized() or _global_rank() != 0:
        return
    hc = HydraConfig.get()
    if not hc.output_subdir:
        return
    new = [o for o in hc.overrides.task if not o.startswith("++ckpt_path=")]
    path = Path(hc.runtime.output_dir) / hc.output_subdir / "overrides.yaml"
    merged: dict[str, str] = {}
    for o in json.loads(original) + new:  # a key given again (a later resume) keeps its last value
        key = o.split("=", 1)[0].lstrip("+~")
        merged.pop(key, None)
        merged[key] = o
    write_text(path, OmegaConf.to_yaml(OmegaConf.create(list(merged.values()))))


#: Variables Lightning's DDP launcher sets in this process's environment.
_DDP_ENV = ("MASTER_ADDR", "MASTER_PORT", "NODE_RANK", "LOCAL_RANK", "WORLD_SIZE", "RANK", "PL_GLOBAL_SEED")


def _end_distributed(env_before: dict) -> None:
    """After a DDP job of a sweep run in this process: close its process group and restore the variables
    its launcher set, so the next job starts its own ranks."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
    for key in _DDP_ENV:
        if key in env_before:
            os.environ[key] = env_before[key]
        else:
            os.environ.pop(key, None)


@hydra.main(config_path=str(CONF_DIR), config_name="train", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> float | None:
    output_dir = Path(cfg.paths.output_dir)
    _record_resumed_overrides()
    env_before = dict(os.environ)
    try:
        metrics = train(cfg)
    except (KeyboardInterrupt, Terminated):
        st = _read_status(output_dir)
        if st.get("status") != "interrupted":  # not yet recorded by train() (e.g. stopped during setup)
            write_status(output_dir, "interrupted")
        raise
    except Exception as e:  # noqa: BLE001 - a sweep records the failed job and goes on
        root = e
        while root.__cause__ is not None:  # Hydra's InstantiationException wraps the real error
            root = root.__cause__
        write_status(output_dir, "failed", error=f"{type(root).__name__}: {root}", traceback=traceback.format_exc())
        if not _in_multirun():
            raise
        log.exception("job %s failed (recorded in %s); the sweep goes on", output_dir, output_dir / STATUS_FILE)
        return optimized_value(cfg, None)
    finally:
        if _in_multirun():
            _end_distributed(env_before)
    return optimized_value(cfg, metrics)


class SweepSummary(Callback):
    """Hydra callback: at the end of a sweep, list each job's status; exit status 1 if any job failed."""

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        jobs = sorted(
            (d for d in sweep_dir.iterdir() if (d / ".hydra").is_dir()),
            key=lambda d: (not d.name.isdigit(), int(d.name) if d.name.isdigit() else 0, d.name),
        )
        failed = []
        print(f"\nsweep {sweep_dir}: {len(jobs)} jobs")
        for d in jobs:
            st = _read_status(d)
            status = st.get("status", "unknown" if not (d / STATUS_FILE).exists() else "unreadable status.json")
            error = (st.get("error") or "").splitlines()
            print(f"  {d.name}: {status}" + (f"  ({error[0]})" if error else ""))
            if status != "completed":
                failed.append(d)
        print(f"compare: vusnet-compare {sweep_dir}")
        if failed:
            print(
                f"{len(failed)} of {len(jobs)} jobs did not complete: see status.json and train.log in "
                + ", ".join(str(d) for d in failed)
            )
            sys.exit(1)


def resume_argv(argv: list[str]) -> list[str]:
    """Rewrite ``resume=<run dir> [overrides]`` into a Hydra command line continuing that run in place."""
    rest = [a for a in argv if not a.startswith("resume=")]
    if any(a in ("-m", "--multirun") for a in rest):
        raise SystemExit("resume=<run dir> continues one run: it cannot be combined with -m/--multirun")
    run_dir = Path(next(a for a in argv if a.startswith("resume=")).split("=", 1)[1]).resolve()
    config = run_dir / ".hydra" / "config.yaml"
    if not config.is_file():
        raise SystemExit(f"resume={run_dir}: no .hydra/config.yaml there (not a vusnet-train run folder)")
    from vusnet.checkpoints import newest_resumable

    last, skipped = newest_resumable(run_dir / "checkpoints")
    for path, reason in skipped:
        print(f"skipping {path}: not a readable vusnet checkpoint ({reason})")
    if last is None:
        raise SystemExit(
            f"resume={run_dir}: no checkpoint in {run_dir / 'checkpoints'} can be continued from"
            + (f" ({len(skipped)} unreadable, listed above)" if skipped else " (none there)")
        )
    overrides = [a for a in rest if not a.startswith("-")]
    try:
        stored = OmegaConf.load(config)
    except Exception as e:  # noqa: BLE001 - YAML and OmegaConf raise many kinds
        raise SystemExit(f"resume={run_dir}: {config} is unreadable ({type(e).__name__}: {e})") from None
    print(f"resuming {run_dir} from {last}")
    for o in overrides:
        key, _, value = o.lstrip("+~").partition("=")
        before = OmegaConf.select(stored, key, default="<unset>", throw_on_resolution_failure=False)
        print(f"  override {key}: {before} -> {value}")
    original = run_dir / ".hydra" / "overrides.yaml"
    original = OmegaConf.to_container(OmegaConf.load(original)) if original.is_file() else []
    os.environ[ENV_RESUMED_OVERRIDES] = json.dumps([o for o in original if not o.startswith("++ckpt_path=")])
    return [
        f"--config-path={run_dir / '.hydra'}",
        "--config-name=config",
        f"hydra.run.dir={run_dir}",
        f"hydra.searchpath=[file://{CONF_DIR}]",
        f"++ckpt_path={last}",
        *rest,
    ]


def ddp_rank_argv(argv: list[str]) -> list[str]:
    """The command line of a DDP rank Lightning started for a sweep job: that job's, plus Lightning's
    per-rank log name (no second ``.hydra`` folder)."""
    job = json.loads(os.environ[ENV_JOB_ARGV])
    tail = [a for a in argv if a.startswith(("hydra.job.name=", "hydra.output_subdir="))]
    return [*job, *tail]


def main() -> None:
    argv = sys.argv[1:]
    if os.environ.get(ENV_JOB_ARGV) and os.environ.get("LOCAL_RANK", "0") != "0":
        sys.argv = [sys.argv[0], *ddp_rank_argv(argv)]
    elif any(a.startswith("resume=") for a in argv):
        sys.argv = [sys.argv[0], *resume_argv(argv)]
    with handled():
        _hydra_main()


if __name__ == "__main__":
    main()
