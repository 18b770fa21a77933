"""Shared helpers of the fault tests (tests/test_faults_*.py): a small full-able file system, damaged files."""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import uuid
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest


@contextlib.contextmanager
def small_disk(parent: Path, size: str = "1m") -> Iterator[Path]:
    """A tmpfs of ``size`` mounted on a fresh folder under ``parent``; skips the test when it can't mount."""
    mnt = parent / f"disk-{uuid.uuid4().hex[:8]}"
    mnt.mkdir(parents=True)
    if shutil.which("mount") is None:
        pytest.skip("no mount command: cannot make a small file system for a disk-full test")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs for a disk-full test: {res.stderr.decode(errors='replace').strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def fill(disk: Path, leave: int = 0) -> None:
    """Fill ``disk`` until at most ``leave`` bytes are free."""
    free = shutil.disk_usage(disk).free
    with open(disk / "filler.bin", "wb") as fh:
        chunk = b"\0" * 4096
        with contextlib.suppress(OSError):
            while free - fh.tell() > leave:
                fh.write(chunk[: max(1, min(4096, free - fh.tell() - leave))])
                fh.flush()


def noise_image(h: int = 48, w: int = 64, seed: int = 0) -> np.ndarray:
    """(h, w, 3) uint8 RGB with texture (so JPEG scan data is long enough to cut)."""
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def write_jpeg(path: Path, image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    assert ok
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.tobytes())
    return buf.tobytes()


def write_png(path: Path, image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    assert ok
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.tobytes())
    return buf.tobytes()
