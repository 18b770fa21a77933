"""A real (non-editable) install: the wheel carries the configs and its commands run outside the checkout.

The wheel is built from a copy of the sources (no build folder in the checkout) and installed without
dependencies into a fresh venv; a ``.pth`` line puts the project venv's site-packages after the venv's
own, so torch & co. come from there while ``vusnet`` itself comes from the wheel (the editable install's
hook in that folder is a ``.pth`` file of its own, which a plain path line does not run).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SOURCES = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "conf", "augment", "datamodules", "vusnet")


def _run(cmd: list[str], cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The bin folder of a fresh venv with the wheel installed."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        item = REPO / name
        if item.is_dir():
            shutil.copytree(item, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        else:
            shutil.copy2(item, src / name)
    pip = [sys.executable, "-m", "pip"]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp / "dist"), str(src)], cwd=tmp)
    (wheel,) = (tmp / "dist").glob("vusnet-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    python = venv / "bin" / "python"
    own = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp).stdout
    (Path(own.strip()) / "zz_project_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([*pip, "--python", str(python), "install", "--no-deps", "-q", str(wheel)], cwd=tmp)
    return venv / "bin"


def _clean_env(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("VUSNET_") and k != "PYTHONPATH"}
    return {**env, **extra}


@pytest.mark.slow
def test_wheel_ships_the_configs(installed):
    (wheel,) = (installed.parent.parent / "dist").glob("vusnet-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for conf in (REPO / "conf").rglob("*.yaml"):
        assert f"vusnet/conf/{conf.relative_to(REPO / 'conf').as_posix()}" in names, conf
    assert "augment/human/licenses/anny-LICENSE.txt" in names


@pytest.mark.slow
def test_installed_commands_run_outside_the_checkout(installed, tmp_path):
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = _run(
        [str(installed / "python"), "-c", "import vusnet.paths as p; print(p.__file__); print(p.CONF_DIR)"],
        cwd=work,
        env=_clean_env(),
    ).stdout.split()
    site = str(installed.parent / "lib")
    assert where[0].startswith(site) and where[1].startswith(site), where  # the wheel's copy, not the checkout

    out = _run(
        [str(installed / "vusnet-train"), "experiment=smoke", "--cfg", "job", "--resolve"], cwd=work, env=_clean_env()
    ).stdout
    assert f"output_root: {work}/outputs" in out
    assert "num_images: 4" in out  # experiment=smoke composed from the packaged configs

    moved = tmp_path / "moved"
    out = _run(
        [str(installed / "vusnet-train"), "experiment=smoke", "--cfg", "job", "--resolve"],
        cwd=work,
        env=_clean_env(VUSNET_OUTPUTS=str(moved)),
    ).stdout
    assert f"output_root: {moved}" in out
