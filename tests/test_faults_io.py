"""augment.io: atomic checked writes (real ENOSPC on a small tmpfs) and the strict image reader."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest

from augment import io as aio
from tests.faults import fill, noise_image, small_disk, write_jpeg, write_png


def test_write_json_roundtrip_and_no_temp_left(tmp_path):
    p = tmp_path / "sub" / "m.json"
    n = aio.write_json(p, {"a": 1.5, "b": [1, 2]}, indent=1)
    assert json.loads(p.read_text()) == {"a": 1.5, "b": [1, 2]}
    assert n == p.stat().st_size
    assert sorted(x.name for x in p.parent.iterdir()) == ["m.json"]
    # permissions of an ordinary file, not mkstemp's 0600
    assert p.stat().st_mode & 0o777 == 0o666 & ~aio._UMASK


def test_unserialisable_json_leaves_old_file(tmp_path):
    p = tmp_path / "status.json"
    aio.write_json(p, {"status": "running"})
    with pytest.raises(TypeError):
        aio.write_json(p, {"bad": object()})
    assert json.loads(p.read_text()) == {"status": "running"}
    assert [x.name for x in tmp_path.iterdir()] == ["status.json"]


def test_exception_inside_atomic_open_keeps_previous_content(tmp_path):
    p = tmp_path / "last.ckpt"
    aio.write_bytes(p, b"old checkpoint")
    with pytest.raises(RuntimeError), aio.atomic_open(p) as fh:
        fh.write(b"half of a new one")
        raise RuntimeError("interrupted")
    assert p.read_bytes() == b"old checkpoint"
    assert [x.name for x in tmp_path.iterdir()] == ["last.ckpt"]


def test_copy_file_is_atomic_and_keeps_the_old_copy_when_the_source_is_missing(tmp_path):
    src, dst = tmp_path / "LICENSE.txt", tmp_path / "out" / "LICENSE.txt"
    src.write_bytes(b"licence text")
    assert aio.copy_file(src, dst) == len(b"licence text")
    assert dst.read_bytes() == b"licence text"
    assert dst.stat().st_mode & 0o777 == 0o666 & ~aio._UMASK
    with pytest.raises(FileNotFoundError):
        aio.copy_file(tmp_path / "missing.txt", dst)
    assert dst.read_bytes() == b"licence text"
    assert [x.name for x in dst.parent.iterdir()] == ["LICENSE.txt"]


def test_interrupt_between_mkstemp_and_the_write_leaves_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "last.ckpt"
    aio.write_bytes(p, b"old checkpoint")

    def interrupted(*args, **kwargs):  # what a signal's exception right after mkstemp looks like
        raise KeyboardInterrupt

    monkeypatch.setattr(aio.os, "fdopen", interrupted)
    with pytest.raises(KeyboardInterrupt):
        aio.write_bytes(p, b"new checkpoint")
    assert p.read_bytes() == b"old checkpoint"
    assert [x.name for x in tmp_path.iterdir()] == ["last.ckpt"]


def test_remove_temporaries_deletes_only_atomic_open_leftovers(tmp_path):
    import tempfile

    (tmp_path / "a" / "b").mkdir(parents=True)
    keep = [tmp_path / "x.jpg", tmp_path / ".hidden", tmp_path / "a" / "b" / "y.tmp-z.json"]
    for k in keep:
        k.write_bytes(b"keep")
    left = [
        tempfile.mkstemp(dir=d, prefix=f".{n}{aio.TMP_TAG}")
        for d, n in ((tmp_path, "x.jpg"), (tmp_path / "a" / "b", "y.json"))
    ]
    for fd, _ in left:
        os.close(fd)
    assert aio.remove_temporaries(tmp_path) == 2
    assert all(k.read_bytes() == b"keep" for k in keep)
    assert not any(os.path.exists(name) for _, name in left)
    assert aio.remove_temporaries(tmp_path) == 0


def test_disk_full_names_path_bytes_needed_and_free(tmp_path):
    with small_disk(tmp_path) as disk:
        target = disk / "status.json"
        aio.write_json(target, {"status": "running"})
        fill(disk, leave=0)
        free = aio.free_bytes(disk)
        doc = {"status": "finished", "blob": "x" * 50_000}
        with pytest.raises(aio.DiskFullError) as ei:
            aio.write_json(target, doc)
        msg = str(ei.value)
        assert str(target) in msg
        needed = len(json.dumps(doc).encode())
        assert f"at least {needed} bytes" in msg
        assert f"{free} bytes are free" in msg
        # nothing lost: the old status.json is intact, no temporary file is left
        assert json.loads(target.read_text()) == {"status": "running"}
        assert sorted(x.name for x in disk.iterdir()) == ["filler.bin", "status.json"]
        assert isinstance(ei.value, OSError)


def test_disk_full_streamed_write_reports_bytes_written(tmp_path):
    with small_disk(tmp_path, "256k") as disk:
        target = disk / "big.bin"
        with pytest.raises(aio.DiskFullError) as ei, aio.atomic_open(target) as fh:
            for _ in range(100):
                fh.write(b"\1" * 8192)
        assert str(target) in str(ei.value)
        assert not target.exists()
        assert list(disk.iterdir()) == []


def test_write_image_roundtrip_png_and_jpeg(tmp_path):
    img = noise_image()
    aio.write_image(tmp_path / "a.png", img)
    np.testing.assert_array_equal(aio.read_image(tmp_path / "a.png"), img)
    aio.write_image(tmp_path / "a.jpg", img)
    back = aio.read_image(tmp_path / "a.jpg")
    assert back.shape == img.shape and back.dtype == np.uint8


def test_sigkill_mid_write_leaves_old_file_intact(tmp_path):
    """A process killed while writing leaves the previous target and at most a hidden .tmp- file."""
    target = tmp_path / "last.ckpt"
    target.write_bytes(b"complete")
    code = textwrap.dedent(
        f"""
        import sys, time
        from augment.io import atomic_open
        with atomic_open({str(target)!r}) as fh:
            fh.write(b"partial" * 1000)
            fh.flush()
            print("writing", flush=True)
            time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, cwd=os.getcwd())
    assert proc.stdout.readline().strip() == b"writing"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert target.read_bytes() == b"complete"
    others = [x.name for x in tmp_path.iterdir() if x.name != "last.ckpt"]
    assert len(others) == 1 and others[0].startswith(".last.ckpt" + aio.TMP_TAG)


# ---------------------------------------------------------------------------------------------- reading


def test_truncated_jpeg_refused_though_opencv_decodes_it(tmp_path):
    p = tmp_path / "cut.jpg"
    data = write_jpeg(p, noise_image(96, 128))
    p.write_bytes(data[: len(data) // 2])
    assert cv2.imread(str(p)) is not None  # OpenCV alone would train on a half-grey image
    with pytest.raises(aio.ImageReadError) as ei:
        aio.read_image(p)
    assert str(p) in str(ei.value) and "truncated JPEG" in str(ei.value)


def test_truncated_and_corrupt_png_refused(tmp_path):
    p = tmp_path / "cut.png"
    data = write_png(p, noise_image())
    p.write_bytes(data[:-20])
    with pytest.raises(aio.ImageReadError, match="truncated PNG"):
        aio.read_image(p)
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(flipped))
    with pytest.raises(aio.ImageReadError, match="CRC mismatch"):
        aio.read_image(p)


@pytest.mark.parametrize("content", [b"", b"not an image at all", b"\xff\xd8\xff"])
def test_garbage_missing_or_empty_image_refused(tmp_path, content):
    p = tmp_path / "x.jpg"
    p.write_bytes(content)
    with pytest.raises(aio.ImageReadError) as ei:
        aio.read_image(p)
    assert str(p) in str(ei.value)
    with pytest.raises(aio.ImageReadError, match="unreadable image"):
        aio.read_image(tmp_path / "missing.png")


def test_intact_images_decode_with_flags(tmp_path):
    img = noise_image()
    write_png(tmp_path / "a.png", img)
    np.testing.assert_array_equal(aio.read_image(tmp_path / "a.png"), img)
    gray = aio.read_image(tmp_path / "a.png", cv2.IMREAD_GRAYSCALE)
    assert gray.shape == img.shape[:2]
    # JPEG with trailing padding after EOI is still whole
    data = write_jpeg(tmp_path / "b.jpg", img)
    (tmp_path / "b.jpg").write_bytes(data + b"\0\0")
    assert aio.read_image(tmp_path / "b.jpg").shape == img.shape


def test_unsynced_writes_are_atomic_and_fsync_paths_flushes_them(tmp_path):
    paths = [tmp_path / "a" / f"{k}.bin" for k in range(3)]
    for k, p in enumerate(paths):
        aio.write_bytes(p, bytes([k]) * 10, fsync=False)
    aio.fsync_paths(paths)
    assert [p.read_bytes() for p in paths] == [bytes([k]) * 10 for k in range(3)]
    assert sorted(x.name for x in (tmp_path / "a").iterdir()) == ["0.bin", "1.bin", "2.bin"]
