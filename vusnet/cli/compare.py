"""``vusnet-compare RUN_OR_SWEEP_DIR... [--table NAME] [--metrics a,b] [--out DIR]``: compare runs.

Reads each run's ``metrics.json`` and ``.hydra/config.yaml`` (a sweep folder contributes every numbered
job under it), prints a markdown table in the layout of the paper's tables, lists the configuration
values that differ between the runs, and writes ``compare.csv`` and ``compare.png`` (bars per run, or
metric against training-set size for ``--table size``). A metric a run did not log shows as ``missing``,
never as zero; a run whose job failed (no metrics.json) is listed as failed.

Tables (``--table``): ``comparison`` (max-IoU 2D detection / instance segmentation, the paper's baseline
comparison), ``ablation`` (detection, instance, part mAP, state match), ``size`` (the same against the
number of training images), ``auto`` (ablation columns).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

TABLES = {
    "comparison": [("2D Det. (IoU)", "test/bbox_max_iou"), ("Ins. Seg. (IoU)", "test/segm_max_iou")],
    "ablation": [("Detection", "test/bbox_map"), ("Instance Seg.", "test/segm_map"), ("Part Seg.", "test/part_map"),
                 ("State Desc.", "test/state_match")],
}
TABLES["size"] = TABLES["ablation"]
TABLES["auto"] = TABLES["ablation"]


@dataclass
class Run:
    path: Path
    name: str
    metrics: dict | None  # None: the job failed before writing metrics
    config: dict = field(default_factory=dict)
    overrides: list[str] = field(default_factory=list)


def _flatten(d, prefix: str = "") -> dict:
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    else:
        out[prefix[:-1]] = d
    return out


def _read_yaml(path: Path):
    return yaml.safe_load(path.read_text()) if path.is_file() else None


def find_runs(paths: list[str]) -> list[Run]:
    """Runs under the given folders: a folder with ``.hydra/`` is a run; otherwise its sub-folders are."""
    runs = []
    for p in map(Path, paths):
        if not p.exists():
            raise SystemExit(f"{p}: no such run or sweep folder")
        candidates = [p] if (p / ".hydra").is_dir() else sorted(
            (d for d in p.iterdir() if (d / ".hydra").is_dir()),
            key=lambda d: (not d.name.isdigit(), int(d.name) if d.name.isdigit() else 0, d.name))
        if not candidates:
            raise SystemExit(f"{p}: neither a run folder (with .hydra/) nor a sweep folder of runs")
        for d in candidates:
            mfile = d / "metrics.json"
            metrics = json.loads(mfile.read_text()) if mfile.is_file() else None
            overrides = _read_yaml(d / ".hydra" / "overrides.yaml") or []
            config = _read_yaml(d / ".hydra" / "config.yaml") or {}
            exp = next((o.split("=", 1)[1] for o in overrides if o.startswith("experiment=")), None)
            name = exp or (" ".join(o for o in overrides if not o.startswith(("hydra.", "++ckpt_path"))) or d.name)
            runs.append(Run(path=d, name=name, metrics=metrics, config=config, overrides=overrides))
    return runs


def differing_values(runs: list[Run]) -> dict[str, list]:
    """Config keys whose values differ between runs (paths and seeds of outputs excluded)."""
    flats = [_flatten(r.config) for r in runs]
    keys = sorted(set().union(*flats)) if flats else []
    skip = ("paths.", "hydra.", "logger.", "callbacks.")
    out = {}
    for k in keys:
        if k.startswith(skip):
            continue
        vals = [f.get(k, "<unset>") for f in flats]
        if any(v != vals[0] for v in vals[1:]):
            out[k] = vals
    return out


def _cell(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "missing"
    return f"{v:.3f}"


def train_size(run: Run) -> int | None:
    """The number of training source images a run used (``data.train.source.max_images`` or the world's)."""
    data = run.config.get("data", {}) or {}
    src = ((data.get("train") or {}).get("source") or {})
    if src.get("max_images"):
        return int(src["max_images"])
    world = data.get("world") or {}
    return int(world["num_images"]) if world.get("num_images") else None


def table_rows(runs: list[Run], columns: list[tuple[str, str]]) -> list[list]:
    rows = []
    for r in runs:
        if r.metrics is None:
            rows.append([r.name] + ["failed"] * len(columns))
        else:
            rows.append([r.name] + [_cell(r.metrics.get(key)) for _, key in columns])
    return rows


def markdown(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def plot(runs: list[Run], columns, table: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(runs) + 3), 4))
    if table == "size":
        sized = sorted(((train_size(r), r) for r in runs if r.metrics is not None and train_size(r)),
                       key=lambda t: t[0])
        for label, key in columns:
            pts = [(n, r.metrics.get(key)) for n, r in sized if r.metrics.get(key) is not None]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=label)
        ax.set_xlabel("training images")
    else:
        width = 0.8 / max(1, len(columns))
        for j, (label, key) in enumerate(columns):
            xs, ys = [], []
            for i, r in enumerate(runs):
                v = None if r.metrics is None else r.metrics.get(key)
                if v is not None:  # missing metrics are not drawn as zero-height bars
                    xs.append(i + j * width)
                    ys.append(v)
            ax.bar(xs, ys, width=width, label=label)
        ax.set_xticks([i + width * (len(columns) - 1) / 2 for i in range(len(runs))])
        ax.set_xticklabels([r.name for r in runs], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("score")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(prog="vusnet-compare", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run folders or sweep folders")
    ap.add_argument("--table", default="auto", choices=sorted(TABLES))
    ap.add_argument("--metrics", default="", help="comma-separated metric keys (overrides --table columns)")
    ap.add_argument("--out", default="", help="folder for compare.csv / compare.png (default: the first argument)")
    args = ap.parse_args(argv)
    runs = find_runs(args.runs)
    columns = [(k, k) for k in args.metrics.split(",") if k] if args.metrics else TABLES[args.table]
    header = ["Method"] + [label for label, _ in columns]
    rows = table_rows(runs, columns)
    if args.table == "size":
        header.insert(1, "train images")
        for row, r in zip(rows, runs):
            row.insert(1, train_size(r) or "missing")
    text = markdown(header, rows)
    diff = differing_values(runs)
    print(text)
    if diff:
        print("\nsettings that differ between these runs:")
        for k, vals in diff.items():
            print(f"  {k}: " + " | ".join(f"{r.name}={v}" for r, v in zip(runs, vals)))
    out = Path(args.out) if args.out else Path(args.runs[0])
    out.mkdir(parents=True, exist_ok=True)
    with (out / "compare.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header + ["path"])
        for row, r in zip(rows, runs):
            w.writerow(row + [str(r.path)])
    plot(runs, columns, args.table, out / "compare.png")
    print(f"\nwrote {out / 'compare.csv'} and {out / 'compare.png'}")
    return text


if __name__ == "__main__":
    main()
