"""Where the project's own folders are (the repository root holds conf/ and outputs/)."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
CONF_DIR = PROJECT_ROOT / "conf"
#: Output root; VUSNET_OUTPUTS moves it (tests point it at a temporary folder).
OUTPUTS_DIR = Path(os.environ.get("VUSNET_OUTPUTS", PROJECT_ROOT / "outputs"))
#: ../shared beside the checkout: real ApolloCar3D material for tests, absent on users' machines.
SHARED_DIR = Path(os.environ.get("VUSNET_SHARED", PROJECT_ROOT.parent / "shared"))
