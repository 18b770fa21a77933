"""Dependencies point one way: vusnet -> datamodules -> augment (every import, also inside functions)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: package -> packages it must not import
FORBIDDEN = {"augment": {"datamodules", "vusnet"}, "datamodules": {"vusnet"}}


def imported_top_packages(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in a file, at any depth (functions, try blocks...)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def test_the_checker_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    body = "def f():\n    try:\n        from vusnet.paths import CONF_DIR\n    except ImportError:\n        pass\n"
    f.write_text("import os\n" + body)
    assert imported_top_packages(f) == [(1, "os"), (4, "vusnet.paths")]


def test_lower_layers_do_not_import_upper_ones():
    bad = []
    for package, forbidden in FORBIDDEN.items():
        for path in sorted((REPO / package).rglob("*.py")):
            for line, module in imported_top_packages(path):
                if module.split(".")[0] in forbidden:
                    bad.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    assert not bad, "imports against vusnet -> datamodules -> augment:\n" + "\n".join(bad)


def test_commands_do_not_import_the_benchmarks():
    """Benchmarks are commands of their own; what a command needs lives in the packages."""
    bad = []
    for path in sorted((REPO / "vusnet" / "cli").rglob("*.py")):
        if path.name == "bench.py":
            continue
        for line, module in imported_top_packages(path):
            if module.startswith("vusnet.bench"):
                bad.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    assert not bad, "\n".join(bad)


#: Import name -> distribution name, where they differ.
DISTRIBUTIONS = {
    "cv2": "opencv-python-headless",
    "yaml": "PyYAML",
    "hydra": "hydra-core",
    "faster_coco_eval": "faster-coco-eval",
    "onnxruntime": "onnxruntime",
    "PIL": "pillow",
}


def test_every_imported_package_is_declared():
    """Third-party imports of the three packages are dependencies or extras in pyproject.toml."""
    import re
    import sys
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    requirements = list(project["dependencies"]) + [
        r for extra in project["optional-dependencies"].values() for r in extra
    ]
    declared = {re.split(r"[<>=!~\[; ]", r, maxsplit=1)[0].lower().replace("_", "-") for r in requirements}
    local = {"augment", "datamodules", "vusnet"}
    missing = set()
    for package in local:
        for path in (REPO / package).rglob("*.py"):
            for _, module in imported_top_packages(path):
                top = module.split(".")[0]
                if top in local or top in sys.stdlib_module_names:
                    continue
                dist = DISTRIBUTIONS.get(top, top).lower().replace("_", "-")
                if dist not in declared:
                    missing.add(f"{top} ({path.relative_to(REPO)})")
    assert not missing, "imported but not declared in pyproject.toml: " + ", ".join(sorted(missing))
