"""Where outputs and caches go, and where a source checkout is: the one resolver for all three packages.

It lives in the lowest layer so that ``augment`` (the human body asset cache) and ``datamodules`` (the
synthetic world cache) use it without importing ``vusnet``; ``vusnet.paths`` re-exports it and registers
it as the ``vusnet_outputs`` resolver of the Hydra configs (``conf/paths/default.yaml``, ``conf/hydra``).
"""

from __future__ import annotations

import os
from pathlib import Path

#: The folder holding ``augment/``, ``datamodules/`` and ``vusnet/`` (a checkout, or site-packages).
PACKAGES_PARENT = Path(__file__).resolve().parent.parent


def source_root() -> Path | None:
    """The source checkout these packages are imported from (editable install or ``PYTHONPATH``),
    recognised by its ``pyproject.toml`` and ``conf/``; ``None`` for an installed wheel."""
    root = PACKAGES_PARENT
    if (root / "pyproject.toml").is_file() and (root / "conf").is_dir():
        return root
    return None


def output_root() -> Path:
    """``$VUSNET_OUTPUTS``, else ``<$VUSNET_ROOT or the working directory>/outputs``.

    Read at each call (not at import), so a process that changes directory or sets the variable after
    importing the package gets the folder it asks for.
    """
    env = os.environ.get("VUSNET_OUTPUTS")
    if env:
        return Path(env)
    return Path(os.environ.get("VUSNET_ROOT") or os.getcwd()) / "outputs"


def cache_dir(name: str) -> Path:
    """``<output_root>/cache/<name>``: rebuildable artefacts (synthetic worlds, body assets...)."""
    return output_root() / "cache" / name
