"""Shared fixtures. Real ApolloCar3D material lives in ../shared (absent on users' machines)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from vusnet.paths import SHARED_DIR

APOLLO_SHARED = SHARED_DIR / "apollocar3d"
# Free disk the end-to-end tests need under pytest's base folder: at their peak they hold about 3 GB of
# checkpoints, worlds and logs there. Below it a full disk fails them one after another and can abort the
# process (a checkpoint or a traced network that cannot be written), hiding what went wrong.
MIN_FREE_GB = float(os.environ.get("VUSNET_TEST_MIN_FREE_GB", "4"))


def _basetemp(config) -> Path:
    given = config.option.basetemp
    return Path(given).parent if given else Path(tempfile.gettempdir())


def _free_gb(path: Path) -> float:
    path = next((p for p in (path, *path.parents) if p.exists()), path)
    return shutil.disk_usage(path).free / 2**30


def pytest_report_header(config) -> str:
    base = _basetemp(config)
    return f"free disk: {_free_gb(base):.1f} GB under {base}, {_free_gb(Path(config.rootpath)):.1f} GB under the repo"


def pytest_collection_finish(session) -> None:
    """Stop before the end-to-end tests when the disk cannot hold what they write, saying so."""
    if not any(item.get_closest_marker("slow") for item in session.items):
        return
    base = _basetemp(session.config)
    free = _free_gb(base)
    if free < MIN_FREE_GB:
        pytest.exit(
            f"only {free:.1f} GB free under {base}; the end-to-end (slow) tests write up to about 3 GB there and "
            f"need {MIN_FREE_GB:g} GB free. Free some space, point --basetemp elsewhere, or run -m 'not slow' "
            "(VUSNET_TEST_MIN_FREE_GB sets the limit).",
            returncode=pytest.ExitCode.USAGE_ERROR,
        )


def pytest_runtest_logreport(report) -> None:
    """Print a failure's traceback when it happens, not only in the summary at the end: a later test that
    takes the process down (a C library's abort) would otherwise take every earlier failure's reason along."""
    if not report.failed:
        return
    import sys

    text = report.longreprtext.splitlines()
    lines = [f"\n--- {report.nodeid} failed ({report.when}) ---", *text[-60:]]
    sys.stderr.write("\n".join(lines) + "\n")
    sys.stderr.flush()


def _need_shared() -> Path:
    if not (APOLLO_SHARED / "car_models_json").is_dir():
        pytest.skip(f"real ApolloCar3D material not found at {APOLLO_SHARED} (only present in the project's CI)")
    return APOLLO_SHARED


@pytest.fixture(scope="session")
def apollo_shared() -> Path:
    """../shared/apollocar3d: 5 real car models, 25 real car_poses files, one old-format pkl."""
    return _need_shared()


@pytest.fixture(scope="session")
def real_models(apollo_shared):
    """{car_id: CarModel} for the real models present in ../shared."""
    from datamodules.apollo_models import APOLLO_CAR_MODELS
    from datamodules.apollocar3d import load_car_model

    name_to_id = {name: i for i, (name, _) in APOLLO_CAR_MODELS.items()}
    out = {}
    for p in sorted((apollo_shared / "car_models_json").glob("*.json")):
        out[name_to_id[p.stem]] = load_car_model(p)
    return out


@pytest.fixture(scope="session")
def real_poses(apollo_shared):
    """[(file stem, [CarPose, ...])] for the 25 real car_poses files."""
    from datamodules.apollocar3d import load_car_poses

    return [(p.stem, load_car_poses(p)) for p in sorted((apollo_shared / "car_poses").glob("*.json"))]


@pytest.fixture(scope="session")
def real_instances(real_models, real_poses):
    """Up to one real (model, pose) pair per real model: the real poses of cars whose model we have."""
    seen = {}
    for _, cars in real_poses:
        for c in cars:
            if c.car_id in real_models and c.car_id not in seen:
                seen[c.car_id] = (real_models[c.car_id], c.pose)
    # Models no real pose refers to get a real pose of another car (poses are model-agnostic).
    spare = [c.pose for _, cars in real_poses for c in cars]
    for i, (cid, m) in enumerate(sorted(real_models.items())):
        if cid not in seen:
            seen[cid] = (m, spare[(7 * i) % len(spare)])
    return [seen[k] for k in sorted(seen)]


def write_json(path: Path, obj) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))
    return path


@pytest.fixture(scope="module")
def module_tmp_path(request, tmp_path_factory) -> Path:
    """A folder shared by one test module's fixtures, deleted after the module unless one of its tests
    failed (as ``tmp_path_retention_policy = "failed"`` does for ``tmp_path``): training runs write
    checkpoints of up to 300 MB each, and a whole suite's would fill a small disk."""
    path = tmp_path_factory.mktemp(request.module.__name__.rpartition(".")[2])
    failed = request.session.testsfailed
    yield path
    if request.session.testsfailed == failed:
        shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def real_parts_dir(real_models, tmp_path_factory) -> Path:
    """Automatic ``vusnet-parts/1`` annotations of the real models, as ``<dir>/<model>.json`` (a model the
    annotator cannot frame gets no file, as with ``vusnet-parts annotate``)."""
    from augment.annotate import FrameError, annotate_mesh
    from augment.parts import save_parts

    out = tmp_path_factory.mktemp("auto_parts")
    for m in real_models.values():
        try:
            ann, _ = annotate_mesh(m.vertices, m.faces, m.name, m.car_type)
        except FrameError:
            continue
        save_parts(ann, out / f"{m.name}.json")
    return out


def near(mask: np.ndarray, radius: int) -> np.ndarray:
    """``mask`` grown by ``radius`` pixels (a square neighbourhood)."""
    import cv2

    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)) > 0


def spread(items: list, n: int) -> list:
    """``n`` items spread evenly over ``items`` (all of them when there are fewer): keeps tests that loop
    over real models fast whatever the number of models present."""
    if len(items) <= n:
        return list(items)
    return [items[round(i * (len(items) - 1) / (n - 1))] for i in range(n)]


@pytest.fixture(scope="session")
def body():
    """The anny body model; its asset is exported once (needs anny) into outputs/cache/human when missing."""
    import importlib.util

    from augment.human.asset import default_asset_path

    path = default_asset_path()
    if not path.exists() and importlib.util.find_spec("anny") is None:
        pytest.skip(f"{path} missing and the 'anny' package is not installed (pip install anny) to build it")
    from augment.human.body import load_body_model

    return load_body_model()
