"""Restricted unpickling: pickles of plain containers and numpy arrays only, nothing executable.

Old ApolloCar3D ``.pkl`` car models (Python-2 pickles of dicts of arrays), VIBE's per-track pose output and
SMPL-X ``.pkl`` model files are read with it: a crafted pickle that names any other class is refused with
``pickle.UnpicklingError``. Pickles of every protocol (0-5) load.
"""

from __future__ import annotations

import pickle

import numpy as np

#: (module, name) pairs a pickle may reference: numpy array, dtype and scalar reconstruction (protocols 0-4:
#: ``_reconstruct``; protocol 5: ``_frombuffer``), and in protocols 0-2, where bytes are stored as text,
#: ``_codecs.encode`` (resolved to :func:`_latin1_bytes`, which only turns text back into bytes).
ALLOWED = frozenset(
    {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("collections", "OrderedDict"),
        ("_codecs", "encode"),
    }
)

#: Encodings protocols 0-2 store bytes with (``_codecs.encode(text, "latin1")``).
_BYTES_ENCODINGS = frozenset({"latin1", "latin-1", "iso-8859-1", "iso8859-1", "l1"})


def _latin1_bytes(text, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """What ``_codecs.encode`` does in a numpy pickle of protocol 0-2: text back to the bytes it stores."""
    if not isinstance(text, str) or not isinstance(encoding, str) or encoding.lower() not in _BYTES_ENCODINGS:
        raise pickle.UnpicklingError(f"refusing _codecs.encode with encoding {encoding!r}: only latin-1 bytes")
    return text.encode("latin1", "strict")


class NumpyOnlyUnpickler(pickle.Unpickler):
    """A ``pickle.Unpickler`` that resolves only :data:`ALLOWED` globals (numpy 1 names map to numpy 2), for
    pickles of any protocol (0-5)."""

    def find_class(self, module: str, name: str):
        if (module, name) not in ALLOWED:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}: only numpy arrays are allowed")
        if (module, name) == ("_codecs", "encode"):
            return _latin1_bytes
        if module.startswith("numpy.core.") and hasattr(np, "_core"):
            module = "numpy._core." + module[len("numpy.core.") :]
        return super().find_class(module, name)
