"""Build hook: ship the Hydra configs (``conf/``) inside the wheel as ``vusnet/conf`` package data.

The checkout keeps ``conf/`` at the top level (the layout the configs are edited in); an installed
package has no checkout, so the build copies the tree into the package. ``vusnet.paths.find_conf_dir``
reads ``<checkout>/conf`` from a checkout (editable install) and ``vusnet/conf`` from a wheel.
Everything else about the package is declared in pyproject.toml.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

CONF = Path(__file__).resolve().parent / "conf"


class BuildWithConf(build_py):
    def run(self):
        super().run()
        if not self.editable_mode:
            if not (CONF / "train.yaml").is_file():
                raise FileNotFoundError(f"{CONF}: the Hydra configs (train.yaml) are missing from the source tree")
            target = Path(self.build_lib) / "vusnet" / "conf"
            shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(CONF, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


setup(cmdclass={"build_py": BuildWithConf})
