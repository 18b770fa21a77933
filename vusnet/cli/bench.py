"""``vusnet-bench NAME [bench.KEY=VALUE ...] [hydra overrides]``: run one benchmark (Hydra app, conf/bench.yaml).

A table on stdout, JSON under ``outputs/bench/NAME.json`` (``bench.out=FILE``). ``NAME`` is a config of
``conf/bench/`` (one per module ``vusnet.bench.NAME``, whose ``main(argv)`` receives every key of the
config but ``name`` as ``KEY=VALUE``). The command line is Hydra's, with two shorthands: the first word
``NAME`` means ``bench=NAME`` and a ``KEY=VALUE`` whose key has no dot means ``bench.KEY=VALUE``::

    vusnet-bench raster bench.repeat=5
    vusnet-bench augment fidelity=true hydra.run.dir=outputs/x
    vusnet-bench -m train bench.backbone=resnet18,resnet50
"""

from __future__ import annotations

import importlib
import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from vusnet.paths import CONF_DIR

#: Benchmarks: the configs in conf/bench/.
BENCHMARKS = tuple(sorted(p.stem for p in (CONF_DIR / "bench").glob("*.yaml")))
#: Top-level keys of conf/bench.yaml (a KEY=VALUE with one of these is not a benchmark option).
TOP_KEYS = ("bench", "paths", "hydra")
#: Hydra flags followed by a value (that value is not the benchmark's name).
FLAGS_WITH_VALUE = ("--cfg", "-c", "--package", "-p", "--config-name", "-cn", "--config-path", "-cp")
FLAGS_WITH_VALUE += ("--config-dir", "-cd", "--info", "-i", "--experimental-rerun")


def hydra_argv(argv: list[str]) -> list[str]:
    """The shorthands rewritten: first bare word ``NAME`` -> ``bench=NAME``; ``KEY=VALUE`` without a dot
    in KEY (and not a top-level key) -> ``bench.KEY=VALUE`` (``+``/``~``/``++`` prefixes kept)."""
    out: list[str] = []
    named = False
    after_flag = False
    for arg in argv:
        if after_flag:
            out.append(arg)
            after_flag = False
            continue
        if arg.startswith("-"):
            out.append(arg)
            after_flag = arg in FLAGS_WITH_VALUE
            continue
        if "=" not in arg:
            if named:
                raise SystemExit(f"vusnet-bench: unexpected {arg!r} (options are KEY=VALUE)")
            out.append(f"bench={arg}")
            named = True
            continue
        key = arg.split("=", 1)[0]
        prefix = key[: len(key) - len(key.lstrip("+~"))]
        bare = key[len(prefix) :]
        if "." not in bare and "/" not in bare and bare not in TOP_KEYS:
            arg = f"{prefix}bench.{arg[len(prefix) :]}"
        out.append(arg)
    return out


def _as_text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return ""
    if isinstance(value, list | tuple):
        return ",".join(_as_text(v) for v in value)
    return str(value)


def run_benchmark(bench: DictConfig) -> dict:
    """Call ``vusnet.bench.<bench.name>.main`` with the config's other keys as ``KEY=VALUE``."""
    opts = OmegaConf.to_container(bench, resolve=True)
    assert isinstance(opts, dict)
    name = opts.pop("name", None)
    if name not in BENCHMARKS:
        raise SystemExit(f"bench.name: {name!r} is not a benchmark ({', '.join(BENCHMARKS)})")
    module = importlib.import_module(f"vusnet.bench.{name}")
    return module.main([f"{k}={_as_text(v)}" for k, v in opts.items()])


@hydra.main(config_path=str(CONF_DIR), config_name="bench", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    run_benchmark(cfg.bench)


def usage() -> str:
    return f"usage: vusnet-bench {{{'|'.join(BENCHMARKS)}}} [bench.KEY=VALUE ...] [hydra overrides]"


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), file=sys.stderr)
        raise SystemExit(0 if argv else 2)
    sys.argv = [sys.argv[0], *hydra_argv(argv)]
    _hydra_main()


if __name__ == "__main__":
    main()
