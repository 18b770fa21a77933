"""Where the project's folders are, in a source checkout and in an installed wheel alike.

- ``CONF_DIR``: the Hydra configs. A checkout (editable install) reads ``<checkout>/conf``; a wheel ships
  the same files as package data in ``vusnet/conf`` (copied there by ``setup.py``'s build step).
- Outputs and caches: :func:`augment.paths.output_root` (``$VUSNET_OUTPUTS``, else ``outputs/`` under
  ``$VUSNET_ROOT`` or the working directory), also the ``${vusnet_outputs:}`` resolver of the configs.
- ``SHARED_DIR``: ``$VUSNET_SHARED``, else ``../shared`` beside the checkout (or beside the working
  directory when installed): real ApolloCar3D material for tests, absent on users' machines.
"""

from __future__ import annotations

import os
from pathlib import Path

from omegaconf import OmegaConf

from augment.paths import PACKAGES_PARENT, cache_dir, output_root, source_root

__all__ = ["CONF_DIR", "OUTPUTS_DIR", "PROJECT_ROOT", "SHARED_DIR", "cache_dir", "find_conf_dir", "output_root"]


def find_conf_dir() -> Path:
    """``<checkout>/conf`` when running from a source checkout, else the ``vusnet/conf`` of the wheel."""
    root = source_root()
    candidates = ([root / "conf"] if root is not None else []) + [Path(__file__).resolve().parent / "conf"]
    for conf in candidates:
        if (conf / "train.yaml").is_file():
            return conf
    raise FileNotFoundError(
        f"vusnet configs not found (looked for train.yaml in {', '.join(map(str, candidates))}); "
        "reinstall the package (pip install .) or run from a checkout"
    )


#: The checkout when running from one; otherwise the folder the packages are installed in.
PROJECT_ROOT = source_root() or PACKAGES_PARENT
CONF_DIR = find_conf_dir()
#: The output root at import time (prefer :func:`output_root`, which reads the environment at each call).
OUTPUTS_DIR = output_root()
_BESIDE = source_root() or Path(os.environ.get("VUSNET_ROOT") or os.getcwd())
SHARED_DIR = Path(os.environ.get("VUSNET_SHARED") or _BESIDE.parent / "shared")

# `${vusnet_outputs:}` and `${vusnet_shared:}` in the configs: the same folders as output_root() and
# SHARED_DIR, one definition for Python and YAML.
OmegaConf.register_new_resolver("vusnet_outputs", lambda: str(output_root()), replace=True)
OmegaConf.register_new_resolver("vusnet_shared", lambda: str(SHARED_DIR), replace=True)
