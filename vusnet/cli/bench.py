"""``vusnet-bench NAME [key=value ...]``: run one benchmark (a table on stdout, JSON under outputs/bench/).

Each benchmark is a module ``vusnet.bench.<NAME>`` with ``main(argv: list[str]) -> dict``.
"""

from __future__ import annotations

import importlib
import sys

BENCHMARKS = ("raster", "augment", "vhi", "train", "pipeline", "gpu")


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in BENCHMARKS:
        print(f"usage: vusnet-bench {{{'|'.join(BENCHMARKS)}}} [key=value ...]", file=sys.stderr)
        raise SystemExit(0 if argv and argv[0] in ("-h", "--help") else 2)
    module = importlib.import_module(f"vusnet.bench.{argv[0]}")
    module.main(argv[1:])


if __name__ == "__main__":
    main()
