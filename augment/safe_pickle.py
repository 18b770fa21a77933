"""Restricted unpickling: pickles of plain containers and numpy arrays only, nothing executable.

Old ApolloCar3D ``.pkl`` car models (Python-2 pickles of dicts of arrays), VIBE's per-track pose output and
SMPL-X ``.pkl`` model files are read with it: a crafted pickle that names any other class is refused with
``pickle.UnpicklingError``.
"""

from __future__ import annotations

import pickle

import numpy as np

#: (module, name) pairs a pickle may reference.
ALLOWED = frozenset(
    {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("collections", "OrderedDict"),
    }
)


class NumpyOnlyUnpickler(pickle.Unpickler):
    """A ``pickle.Unpickler`` that resolves only :data:`ALLOWED` globals (numpy 1 names map to numpy 2)."""

    def find_class(self, module: str, name: str):
        if (module, name) not in ALLOWED:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}: only numpy arrays are allowed")
        if module == "numpy.core.multiarray" and hasattr(np, "_core"):
            module = "numpy._core.multiarray"
        return super().find_class(module, name)
