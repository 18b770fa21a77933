"""Checked file writes and the strict image reader: every file the project writes goes through here.

A write never leaves a file under its real name that is only partly written: :func:`atomic_open` writes a
temporary file in the target's own folder (so the rename cannot cross file systems), flushes and fsyncs
it, renames it over the target and fsyncs the folder. A failed write removes the temporary file and leaves
the previous content of the target (if any) untouched. A full disk is reported as :class:`DiskFullError`
naming the path, the bytes the write needed and the bytes free.

:func:`read_image` is the one image reader: it refuses a JPEG or PNG that is truncated or whose
structure is corrupt (which OpenCV would otherwise decode into a partly grey image with a warning on
stderr), and any file OpenCV cannot decode, with :class:`ImageReadError` naming the file and the reason.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import struct
import tempfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np

#: Prefix of temporary files (``.<name>.tmp-XXXX``): a crash before the rename leaves only such a file.
TMP_TAG = ".tmp-"

# The process umask, read once (os.umask can only be read by setting it); new files get 0o666 & ~umask.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


class DiskFullError(OSError):
    """A write ran out of space; the message names the path, the bytes needed and the bytes free."""

    def __str__(self) -> str:
        return str(self.args[1]) if len(self.args) > 1 else super().__str__()


class ImageReadError(ValueError):
    """An image file is missing, truncated or corrupt; the message names the file and the reason."""


def free_bytes(folder: str | Path) -> int:
    """Bytes available to this process on the file system holding ``folder`` (-1 when unknown)."""
    try:
        return int(shutil.disk_usage(folder).free)
    except OSError:
        return -1


def _disk_full(path: Path, needed: int, cause: OSError) -> DiskFullError:
    free = free_bytes(path.parent)
    err = DiskFullError(
        errno.ENOSPC,
        f"{path}: no space left on device: the write needs at least {needed} bytes, {free} bytes are free",
    )
    err.filename = str(path)
    err.__cause__ = cause
    return err


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # e.g. a file system that does not open folders
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class _CountingFile:
    """File wrapper that counts bytes handed to ``write`` (for the "bytes needed" of a disk-full error)."""

    def __init__(self, fh: IO[Any]):
        self._fh = fh
        self.count = 0

    def write(self, data) -> int:
        n = self._fh.write(data)
        self.count += len(data) if n is None else n
        return n

    def __getattr__(self, name: str):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None


@contextlib.contextmanager
def atomic_open(
    path: str | Path, mode: str = "wb", size_hint: int = 0, fsync: bool = True, **open_kw
) -> Iterator[IO[Any]]:
    """Open ``path`` for writing such that it appears complete or not at all.

    ``mode`` is ``"wb"`` or ``"w"`` (text, ``open_kw`` such as ``encoding``/``newline`` pass through).
    Missing parent folders are created. ``size_hint`` (bytes) is what a disk-full message reports when it
    exceeds the bytes written so far. Raises :class:`DiskFullError` on ENOSPC/EDQUOT; the target keeps its
    previous content on any failure. ``fsync=False`` keeps the temporary-file-and-rename (no reader ever
    sees a partial file) but leaves flushing to disk to the caller: for bulk writes into a folder that is
    itself published as a whole after :func:`fsync_paths` (the synthetic world build).
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open: mode must be 'wb' or 'w', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if mode == "w":
        open_kw.setdefault("encoding", "utf-8")
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}{TMP_TAG}")
    tmp = Path(tmp_name)
    try:
        fh = os.fdopen(fd, mode, **open_kw)
    except BaseException:  # e.g. a signal's exception here: the temporary file goes with it
        with contextlib.suppress(OSError):  # io.open closes the fd itself on some failures
            os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    counting = _CountingFile(fh)
    try:
        try:
            yield counting
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        finally:
            fh.close()
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise _disk_full(path, max(counting.count, size_hint), exc) from exc
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if fsync:
        _fsync_dir(path.parent)


def remove_temporaries(folder: str | Path) -> int:
    """Delete the temporary files that :func:`atomic_open` left under ``folder`` (recursively); returns how
    many. An exception raised by a signal between ``mkstemp`` creating the file and the writer's ``try``
    can leave one (Python runs signal handlers between any two bytecodes, including inside ``mkstemp``):
    a command that stops on a signal and leaves its output folder behind sweeps it with this."""
    removed = 0
    for p in Path(folder).rglob(f".*{TMP_TAG}*"):
        with contextlib.suppress(FileNotFoundError):
            if p.is_file() and not p.is_symlink():
                p.unlink()
                removed += 1
    return removed


def fsync_paths(paths) -> None:
    """fsync files written with ``fsync=False`` and their folders (each once): after this they are on
    disk. Cheaper than fsyncing each file as it is written (the kernel has usually written them back by
    then), and unlike ``os.sync()`` it does not wait for other processes' writes."""
    folders = set()
    for p in paths:
        p = Path(p)
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        folders.add(p.parent)
    for folder in sorted(folders):
        _fsync_dir(folder)


def write_bytes(path: str | Path, data: bytes | bytearray | memoryview, fsync: bool = True) -> int:
    """Atomically write ``data`` to ``path``; returns the number of bytes written (``fsync``: see
    :func:`atomic_open`)."""
    data = bytes(data)
    with atomic_open(path, "wb", size_hint=len(data), fsync=fsync) as fh:
        fh.write(data)
    return len(data)


def copy_file(src: str | Path, dst: str | Path, fsync: bool = True) -> int:
    """Atomically copy the bytes of ``src`` to ``dst`` (a file that is copied appears complete or not at all,
    unlike ``shutil.copy``); returns the number of bytes written."""
    return write_bytes(dst, Path(src).read_bytes(), fsync=fsync)


def write_text(path: str | Path, text: str, encoding: str = "utf-8", fsync: bool = True) -> int:
    """Atomically write ``text`` to ``path``; returns the number of bytes written."""
    return write_bytes(path, text.encode(encoding), fsync=fsync)


def write_json(path: str | Path, obj: Any, fsync: bool = True, **dumps_kw) -> int:
    """Atomically write ``json.dumps(obj, **dumps_kw)``; the document is serialised before the file opens,
    so an unserialisable value leaves no file behind. Returns the number of bytes written."""
    return write_text(path, json.dumps(obj, **dumps_kw), fsync=fsync)


def encode_image(path: str | Path, image: np.ndarray, rgb: bool = True) -> bytes:
    """Encode ``image`` ((H, W) or (H, W, 3|4) uint8/uint16) in the format of ``path``'s extension.

    ``rgb=True`` means a 3/4-channel image is RGB(A) and is swapped to OpenCV's BGR(A) order.
    """
    path = Path(path)
    image = np.asarray(image)
    if rgb and image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_RGB2BGR if image.shape[2] == 3 else cv2.COLOR_RGBA2BGRA
        image = cv2.cvtColor(image, code)
    ext = path.suffix.lower() or ".png"
    ok, buf = cv2.imencode(ext, image)
    if not ok:
        raise ValueError(f"{path}: OpenCV cannot encode a {image.shape} {image.dtype} image as {ext}")
    return buf.tobytes()


def write_image(path: str | Path, image: np.ndarray, rgb: bool = True) -> int:
    """Atomically write ``image`` encoded by ``path``'s extension (see :func:`encode_image`); returns bytes."""
    return write_bytes(path, encode_image(path, image, rgb=rgb))


# ---------------------------------------------------------------------------------------------- reading

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG markers without a length field (SOI, EOI, RSTn, TEM).
_JPEG_STANDALONE = {0xD8, 0xD9, 0x01, *range(0xD0, 0xD8)}


def _check_png(data: bytes) -> str | None:
    """None when every chunk is complete with a matching CRC and IEND ends the file, else the reason."""
    pos = len(_PNG_SIGNATURE)
    first = True
    while True:
        if pos + 8 > len(data):
            return f"truncated PNG: file ends inside a chunk header at byte {pos} of {len(data)} (no IEND)"
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 8 + length + 4
        if end > len(data):
            return f"truncated PNG: chunk {ctype!r} at byte {pos} needs {end} bytes, the file has {len(data)}"
        if first and ctype != b"IHDR":
            return f"corrupt PNG: first chunk is {ctype!r}, expected b'IHDR'"
        first = False
        crc = struct.unpack(">I", data[end - 4 : end])[0]
        if zlib.crc32(data[pos + 4 : pos + 8 + length]) & 0xFFFFFFFF != crc:
            return f"corrupt PNG: CRC mismatch in chunk {ctype!r} at byte {pos}"
        if ctype == b"IEND":
            return None
        pos = end


def _check_jpeg(data: bytes) -> str | None:
    """None when the marker segments up to the scan are complete and the file ends with EOI, else why."""
    pos = 2
    while True:
        if pos + 4 > len(data):
            return f"truncated JPEG: file ends in the headers at byte {pos} of {len(data)}"
        if data[pos] != 0xFF:
            return f"corrupt JPEG: expected a marker at byte {pos}, found 0x{data[pos]:02x}"
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _JPEG_STANDALONE:
            pos += 2
            continue
        seg_len = struct.unpack(">H", data[pos + 2 : pos + 4])[0]
        if seg_len < 2 or pos + 2 + seg_len > len(data):
            return f"truncated JPEG: marker 0xff{marker:02x} at byte {pos} runs past the end of the file"
        pos += 2 + seg_len
        if marker == 0xDA:  # start of scan: entropy-coded data follows, the file must end with EOI
            break
    tail = data.rstrip(b"\x00\r\n ")
    if not tail.endswith(b"\xff\xd9"):
        return f"truncated JPEG: no end-of-image marker (file of {len(data)} bytes ends inside the scan data)"
    return None


def check_image_bytes(data: bytes) -> str | None:
    """The reason a JPEG/PNG byte string is truncated or corrupt, or None (other formats: None)."""
    if data.startswith(_PNG_SIGNATURE):
        return _check_png(data)
    if data.startswith(b"\xff\xd8"):
        return _check_jpeg(data)
    return None


def read_image(path: str | Path, flags: int = cv2.IMREAD_COLOR, rgb: bool = True) -> np.ndarray:
    """Decode an image file strictly.

    Returns (H, W, 3) uint8 RGB for the default ``flags`` (``rgb=False`` keeps OpenCV's BGR), (H, W) for
    ``cv2.IMREAD_GRAYSCALE``, the stored layout for ``cv2.IMREAD_UNCHANGED``. Raises
    :class:`ImageReadError` naming the file when it is missing, empty, truncated, corrupt (JPEG/PNG
    structure) or not decodable.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageReadError(f"{path}: unreadable image ({exc.strerror or exc})") from exc
    if not data:
        raise ImageReadError(f"{path}: unreadable image (empty file)")
    reason = check_image_bytes(data)
    if reason is not None:
        raise ImageReadError(f"{path}: unreadable image ({reason})")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None or img.size == 0:
        raise ImageReadError(f"{path}: unreadable image (not a decodable image file)")
    if rgb and img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
    return img


__all__ = [
    "TMP_TAG",
    "remove_temporaries",
    "DiskFullError",
    "ImageReadError",
    "atomic_open",
    "check_image_bytes",
    "encode_image",
    "free_bytes",
    "fsync_paths",
    "read_image",
    "write_bytes",
    "write_image",
    "write_json",
    "write_text",
]
