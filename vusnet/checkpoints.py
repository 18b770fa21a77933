"""The one checkpoint loader and writer of vusnet (eval, predict, resume, weight initialisation).

Reading: :func:`read_checkpoint` always uses ``torch.load(weights_only=True)`` (tensors and plain values
only; a checkpoint cannot run code) and turns every failure into :class:`CheckpointError` whose message
reads ``PATH: not a readable vusnet checkpoint (reason)``: missing, empty, truncated (a disk that filled
up mid-write), corrupt, or holding objects other than tensors and plain values. It never passes on
torch's advice to retry with ``weights_only=False``.

Writing: :class:`AtomicCheckpointIO` is Lightning's checkpoint IO writing through :func:`augment.io.atomic_open`,
so ``last.ckpt`` is either the previous complete file or the new complete file, never a truncated one
under its real name; a full disk raises :class:`augment.io.DiskFullError` naming the path.

Resuming: :func:`newest_resumable` picks the newest checkpoint of a run that loads and holds a training
state, and names the ones it skipped with their reasons.
"""

from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.pytorch.callbacks import Callback

from augment.io import TMP_TAG, atomic_open

#: Keys a Lightning checkpoint needs to continue training (``best.ckpt`` is weights only: not resumable).
RESUME_KEYS = ("state_dict", "optimizer_states", "loops", "global_step", "epoch")


class CheckpointError(ValueError):
    """A checkpoint file cannot be used; the message names the file and the reason."""

    def __init__(self, path: str | Path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{path}: not a readable vusnet checkpoint ({reason})")


_TRUNCATED_ZIP = "truncated or corrupt archive (the file is incomplete, e.g. written to a full disk)"


def _reason(exc: BaseException) -> str:
    """A short reason for a failed ``torch.load`` (without torch's weights_only advice)."""
    msg = str(exc)
    if isinstance(exc, pickle.UnpicklingError):
        found = re.search(r"Unsupported global: GLOBAL (\S+)", msg)
        if found:
            return f"it holds a {found.group(1)} object; only tensors and plain values are loaded"
        if "Weights only load failed" in msg:
            tail = msg.split("WeightsUnpickler error:", 1)[-1].strip().splitlines()
            first = tail[0] if tail else ""
            return f"it holds objects other than tensors and plain values ({first[:160]})"
        return f"corrupt pickle data ({msg[:160]})"
    if isinstance(exc, EOFError):
        return "the file is empty or ends early (truncated)"
    if "central directory" in msg or isinstance(exc, zipfile.BadZipFile):
        return _TRUNCATED_ZIP
    first = msg.strip().splitlines()[0] if msg.strip() else ""
    return f"truncated or corrupt ({type(exc).__name__}: {first[:160]})"


def read_checkpoint(
    path: str | Path, map_location: Any = "cpu", require: tuple[str, ...] = ("state_dict",)
) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; raise :class:`CheckpointError` unless it is a dict with
    the ``require`` keys (default: a Lightning checkpoint's ``state_dict``; ``()`` accepts any dict)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "no such file")
    if path.stat().st_size == 0:
        raise CheckpointError(path, "the file is empty (0 bytes)")
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except PermissionError as exc:
        raise CheckpointError(path, f"cannot read it: {exc.strerror or exc}") from None
    except Exception as exc:  # torch raises RuntimeError, OSError, UnpicklingError, EOFError... on bad files
        with path.open("rb") as fh:
            zip_head = fh.read(4) == b"PK\x03\x04"
        if zip_head and not zipfile.is_zipfile(path):  # torch's format is a zip: its directory is at the end
            raise CheckpointError(path, _TRUNCATED_ZIP) from None
        raise CheckpointError(path, _reason(exc)) from None
    if not isinstance(obj, dict):
        raise CheckpointError(path, f"expected a dict of tensors and values, got {type(obj).__name__}")
    missing = [k for k in require if k not in obj]
    if missing:
        raise CheckpointError(path, f"no {', '.join(repr(k) for k in missing)} in it (keys: {sorted(obj)[:8]})")
    return obj


def load_module(cls, path: str | Path, map_location: Any = "cpu", **kwargs):
    """``cls.load_from_checkpoint`` of a checked file: the LightningModule ``cls`` rebuilt from ``path``.

    The file is checked by :func:`read_checkpoint` first, so Lightning (also ``weights_only=True``) only
    sees a complete checkpoint; a checkpoint of another network layout is a :class:`CheckpointError` too.
    """
    path = Path(path)
    read_checkpoint(path, map_location="cpu", require=("state_dict", "hyper_parameters"))
    try:
        return cls.load_from_checkpoint(str(path), map_location=map_location, weights_only=True, **kwargs)
    except (RuntimeError, KeyError, TypeError) as exc:  # e.g. a checkpoint of another network layout
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise CheckpointError(path, f"does not fit {cls.__name__}: {type(exc).__name__}: {first[:200]}") from None


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoint IO that writes atomically (:func:`augment.io.atomic_open`) and reads through
    :func:`read_checkpoint`. Pass it as a trainer plugin: ``Trainer(plugins=[AtomicCheckpointIO()])``."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__}.save_checkpoint takes no storage_options, got {storage_options}")
        with atomic_open(path, "wb") as fh:
            torch.save(checkpoint, fh)

    def load_checkpoint(self, path, map_location: Any | None = None, weights_only: bool | None = None) -> dict:
        # weights_only is always on, whatever the caller asks for.
        return read_checkpoint(path, map_location=map_location or "cpu", require=())


class SaveOnTerminate(Callback):
    """When Lightning stops a fit on SIGTERM (or SIGINT, see :mod:`vusnet.signals`), write ``last.ckpt``
    into ``dirpath`` before the trainer tears down: the state after the last finished batch, the same
    point in the loop as a step checkpoint, so ``resume=`` continues from there. ``saved`` is its path."""

    def __init__(self, dirpath: str | Path):
        self.dirpath = Path(dirpath)
        self.saved: Path | None = None

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        if isinstance(exception, SIGTERMException) and trainer.state.fn == "fit":
            path = self.dirpath / "last.ckpt"
            trainer.save_checkpoint(path)
            self.saved = path


def save_weights(checkpoint_or_state: dict[str, Any], path: str | Path) -> None:
    """Atomically ``torch.save`` a dict (e.g. a state dict) to ``path``."""
    with atomic_open(path, "wb") as fh:
        torch.save(checkpoint_or_state, fh)


def newest_resumable(ckpt_dir: str | Path) -> tuple[Path | None, list[tuple[Path, str]]]:
    """The newest checkpoint in ``ckpt_dir`` that loads and holds a training state (:data:`RESUME_KEYS`),
    and the ``(path, reason)`` of every newer one skipped. Newest = latest modification time, ``last.ckpt``
    first on a tie; an older ``last.ckpt`` of the same ``global_step`` is taken instead of the newest (an
    epoch checkpoint is written at the end of validation, after the step checkpoint of the epoch's last
    step; when ``max_steps`` stopped the fit there, Lightning resumed from the epoch checkpoint enters no
    further epoch and trains nothing, from ``last.ckpt`` it goes on). Returns ``(None, skipped)`` when none
    can be resumed."""
    ckpt_dir = Path(ckpt_dir)
    files = [p for p in ckpt_dir.glob("*.ckpt") if p.is_file() and TMP_TAG not in p.name]
    files.sort(key=lambda p: (p.stat().st_mtime, p.name == "last.ckpt"), reverse=True)
    skipped: list[tuple[Path, str]] = []
    for i, p in enumerate(files):
        try:
            step = read_checkpoint(p, require=RESUME_KEYS).get("global_step")
        except CheckpointError as exc:
            skipped.append((p, exc.reason))
            continue
        last = ckpt_dir / "last.ckpt"
        if last in files[i + 1 :]:
            try:
                if read_checkpoint(last, require=RESUME_KEYS).get("global_step") == step:
                    return last, skipped
            except CheckpointError:
                pass  # older than the chosen one: not a skipped newer checkpoint
        return p, skipped
    return None, skipped


__all__ = [
    "RESUME_KEYS",
    "AtomicCheckpointIO",
    "SaveOnTerminate",
    "CheckpointError",
    "load_module",
    "newest_resumable",
    "read_checkpoint",
    "save_weights",
]
