"""Small helpers shared by the benchmarks: key=value arguments, medians, tables, JSON output."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path

from vusnet.paths import output_root


def parse_kv(argv: list[str], defaults: dict) -> dict:
    """``key=value`` arguments over ``defaults``; values are cast to the default's type."""
    out = dict(defaults)
    for arg in argv:
        if "=" not in arg:
            raise SystemExit(f"expected key=value, got {arg!r}")
        k, v = arg.split("=", 1)
        if k not in defaults:
            raise SystemExit(f"unknown option {k!r}; options: {', '.join(defaults)}")
        d = defaults[k]
        if isinstance(d, bool):
            out[k] = v.lower() in ("1", "true", "yes", "on")
        elif isinstance(d, int):
            out[k] = int(v)
        elif isinstance(d, float):
            out[k] = float(v)
        else:
            out[k] = v
    return out


def time_ms(fn: Callable[[], object], repeat: int, warmup: int = 1) -> list[float]:
    """Wall times of ``fn()`` in milliseconds, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def median(xs: list[float]) -> float:
    return float(statistics.median(xs)) if xs else float("nan")


def print_table(header: list[str], rows: list[list]) -> None:
    cells = [[str(h) for h in header]] + [[f"{c:.2f}" if isinstance(c, float) else str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    for j, r in enumerate(cells):
        print(" | ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
        if j == 0:
            print("-+-".join("-" * w for w in widths))


def write_json(result: dict, name: str, out: str | None = None) -> Path:
    from augment.io import write_json as atomic_write_json

    path = Path(out) if out else output_root() / "bench" / f"{name}.json"
    atomic_write_json(path, result, indent=2, sort_keys=True)
    print(f"wrote {path}")
    return path
