"""``vusnet-compare RUN_OR_SWEEP_DIR... [--table NAME] [--metrics a,b] [--out DIR]``: compare runs.

Reads each run's ``metrics.json``, ``status.json`` and ``.hydra/`` (a sweep folder contributes every
numbered job under it), prints a markdown table in the layout of the paper's tables, lists the overrides
and configuration values that differ between the runs, and writes ``compare.csv`` (one row per run) and
``compare.png`` (bars per run, or metric against training-set size for ``--table size``). A metric a run
did not log shows as ``missing``, never as zero; a run whose job failed shows as ``failed`` (its error is
listed), one that has not finished (still running, or killed) as ``incomplete``, one with a file that
cannot be read (a corrupt ``metrics.json``, ``status.json`` or ``.hydra/*.yaml``) as ``unreadable`` (the
file and the reason are listed); the other runs print as usual.

Tables (``--table``; ``auto`` takes the one the runs' experiments name in ``paper.table``):
``comparison`` (methods x max-IoU 2D detection / instance segmentation, the baseline comparison),
``ablation`` (methods x detection, instance, part mAP, state match, VHI detection and semantics mAP:
the data-pipeline ablation; every table with the state match also shows what the all-closed predictor
scores and the state F1), ``structure``, ``envmap`` and ``vhi`` (tasks x runs, as the paper prints the
network-structure, environment-map and VHI comparison tables; ``vhi`` adds the ground-truth-box and
person figures), ``size`` (runs with their number of training images; the plot is metric against size).
Rows are named by each experiment's ``paper.row`` (e.g. "Mask-RCNN + Our Data"), else by the
experiment or the overrides.

Runs that differ only by seed (same overrides and configuration but ``seed``) share one row: each cell
reads ``mean ± std (n=k)`` over the k runs of the row that completed (sample standard deviation), and the
plot draws the mean with +- one standard deviation; ``--per-seed`` keeps one row per run.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from augment.io import atomic_open, write_bytes

_MAP_COLUMNS = [
    ("Detection", "test/bbox_map"),
    ("Instance Seg.", "test/segm_map"),
    ("Part Seg.", "test/part_map"),
    ("State Desc.", "test/state_match"),
    ("State all-closed", "test/state_match_all_closed"),
    ("State F1", "test/state_f1"),
]
#: The part and state heads on the ground-truth boxes (``vusnet.metrics.evaluator``'s ``gtbox_*``), apart
#: from the detector: the part mask's IoU beside the whole car's (what a head that learnt only the car
#: scores), the state items' macro ROC AUC and the box classifier's car_uncommon-against-car AUC (0.5: chance).
_GTBOX_COLUMNS = [
    ("Part IoU, GT boxes", "test/gtbox_part_iou"),
    ("Part IoU, whole car", "test/gtbox_part_iou_whole_car"),
    ("State AUC, GT boxes", "test/gtbox_state_auc"),
    ("Uncommon AUC, GT boxes", "test/gtbox_uncommon_auc"),
]
#: The rows after detection of the tables with tasks as rows.
_TASK_ROWS = [
    ("Ins. Seg. (mAP)", "test/segm_map"),
    ("Part Seg. (mAP)", "test/part_map"),
    ("State Description", "test/state_match"),
    ("State all-closed", "test/state_match_all_closed"),
    ("State F1", "test/state_f1"),
    *_GTBOX_COLUMNS,
]
#: The VHI parsing columns: detection mAP and description ("semantics") mAP on detected boxes.
_VHI_COLUMNS = [("VHI Detection", "test/vhi_det_map"), ("VHI Semantics", "test/vhi_desc_map")]
TABLES = {
    "comparison": [("2D Det. (IoU)", "test/bbox_max_iou"), ("Ins. Seg. (IoU)", "test/segm_max_iou")],
    "ablation": _MAP_COLUMNS + _GTBOX_COLUMNS + _VHI_COLUMNS,
    "vhi": [
        ("VHI Detection (mAP)", "test/vhi_det_map"),
        ("VHI Detection, random scores", "test/vhi_det_map_chance"),
        ("VHI Description (mAP)", "test/vhi_desc_map"),
        ("VHI Description (match)", "test/vhi_desc_match"),
        ("VHI Detection, GT boxes (mAP)", "test/vhi_gt_det_map"),
        ("VHI Detection, GT boxes, random scores", "test/vhi_gt_det_map_chance"),
        ("VHI Description, GT boxes (mAP)", "test/vhi_gt_desc_map"),
        ("Person (box mAP)", "test/person_bbox_map"),
        ("Person (keypoint mAP)", "test/kp_map"),
    ],
    "structure": [("Detection (mAP)", "test/bbox_map"), *_TASK_ROWS],
    "envmap": [("2D Detection (mAP)", "test/bbox_map"), *_TASK_ROWS],
    "size": _MAP_COLUMNS + _GTBOX_COLUMNS,
}
#: Tables the paper prints with tasks as rows and runs as columns.
TRANSPOSED = {"structure", "envmap", "vhi"}
#: The first header cell of each table.
FIRST_HEADER = {
    "comparison": "Methods",
    "ablation": "Fine-Grained Vehicle Perception",
    "structure": "Tasks",
    "envmap": "Tasks",
    "vhi": "Tasks",
    "size": "Training data",
}
#: ``paper.row`` order within each table (the paper's row order).
ROW_ORDER = {
    "comparison": [
        "Mask-RCNN + Existing Data",
        "Mask-RCNN + Editing Data",
        "Mask-RCNN + Our Data",
        "Mask-RCNN + Rendering Data",
        "Our Network + Existing Data",
        "Our Network + Editing Data",
        "Our Network + Rendering Data",
        "Our Network + Our Data",
    ],
    "ablation": [
        "VUS Data",
        "VUS Data + VUS Network",
        "VUS Data + VHI Data + VUS Network",
        "VUS Data + VHI Data + VUS Network + VHI Network",
    ],
    "vhi": ["Faster-RCNN", "Ours"],
    "structure": ["S. B. Retrained", "S. B. Frozen", "T. B. Frozen"],
    "envmap": ["w/o Env. Map", "with Env. Map"],
}


@dataclass
class Run:
    path: Path
    name: str
    metrics: dict | None  # None: the job failed or has not finished (no metrics.json)
    config: dict = field(default_factory=dict)
    overrides: list[str] = field(default_factory=list)
    status: dict = field(default_factory=dict)  # status.json (status, error, ...); {} for older runs
    unreadable: str | None = None  # "FILE: reason" when one of the run's files cannot be read
    # A row of runs that differ only by seed (:func:`group_seeds`): ``metrics`` holds the means over the
    # completed members, ``std`` the sample standard deviations and ``n`` the counts per metric.
    members: list = field(default_factory=list)
    std: dict = field(default_factory=dict)
    n: dict = field(default_factory=dict)

    @property
    def state(self) -> str:
        """``completed`` | ``failed`` | ``incomplete`` (running, killed or interrupted) | ``unreadable``."""
        if self.unreadable is not None:
            return "unreadable"
        if self.metrics is not None:
            return "completed"
        return "failed" if self.status.get("status", "failed") == "failed" else "incomplete"

    @property
    def paper(self) -> dict:
        return self.config.get("paper") or {}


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


def _read_run(d: Path) -> Run:
    """A run folder's files; a file that cannot be read or has the wrong shape makes the run ``unreadable``
    (naming the file and the reason) instead of stopping the comparison."""
    run = Run(path=d, name="", metrics=None)
    files = (
        ("metrics", d / "metrics.json", json.loads, dict, None),
        ("status", d / "status.json", json.loads, dict, {}),
        ("overrides", d / ".hydra" / "overrides.yaml", yaml.safe_load, list, []),
        ("config", d / ".hydra" / "config.yaml", yaml.safe_load, dict, {}),
    )
    for attr, path, parse, kind, absent in files:
        if not path.is_file():
            setattr(run, attr, absent)
            continue
        try:
            value = parse(path.read_text())
            if value is None and path.suffix == ".yaml":  # an empty YAML file, as before
                value = absent
            if not isinstance(value, kind):
                raise ValueError(f"expected a {'mapping' if kind is dict else 'list'}, got {type(value).__name__}")
        except (OSError, UnicodeDecodeError, ValueError, yaml.YAMLError) as e:
            reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            run.unreadable = run.unreadable or f"{path}: {type(e).__name__}: {reason}"
            setattr(run, attr, absent)
            continue
        setattr(run, attr, value)
    if run.unreadable is not None:
        run.metrics = None
    return run


def find_runs(paths: list[str]) -> list[Run]:
    """Runs under the given folders: a folder with ``.hydra/`` is a run; otherwise its sub-folders are."""
    runs = []
    for p in map(Path, paths):
        if not p.exists():
            raise SystemExit(f"{p}: no such run or sweep folder")
        candidates = (
            [p]
            if (p / ".hydra").is_dir()
            else sorted(
                (d for d in p.iterdir() if (d / ".hydra").is_dir()),
                key=lambda d: (not d.name.isdigit(), int(d.name) if d.name.isdigit() else 0, d.name),
            )
        )
        if not candidates:
            raise SystemExit(f"{p}: neither a run folder (with .hydra/) nor a sweep folder of runs")
        for d in candidates:
            runs.append(_read_run(d))
    _name_runs(runs)
    return runs


def _name_runs(runs: list[Run]) -> None:
    """Row names: ``paper.row``, else the experiment, else the overrides; the overrides that differ
    between runs of the same name are appended, then the folder, so no two rows read the same."""
    for r in runs:
        exp = next((o.split("=", 1)[1] for o in r.overrides if o.startswith("experiment=")), None)
        r.name = r.paper.get("row") or exp or (" ".join(_own_overrides(r)) or r.path.name)
    for name in {r.name for r in runs}:
        same = [r for r in runs if r.name == name]
        if len(same) < 2:
            continue
        shared = set.intersection(*(set(_own_overrides(r)) for r in same))
        for r in same:
            extra = [o for o in _own_overrides(r) if o not in shared and not o.startswith("experiment=")]
            r.name = f"{name} ({' '.join(extra)})" if extra else name
        if len({r.name for r in same}) < len(same):
            for r in same:
                r.name = f"{r.name} [{r.path.name}]"


def _own_overrides(run: Run) -> list[str]:
    return [o for o in run.overrides if not o.startswith(("hydra.", "++ckpt_path"))]


def differing_overrides(runs: list[Run]) -> list[tuple[Run, list[str]]]:
    """Each run's command-line overrides that not every run shares."""
    if not runs:
        return []
    shared = set.intersection(*(set(_own_overrides(r)) for r in runs))
    return [(r, [o for o in _own_overrides(r) if o not in shared]) for r in runs]


def pick_table(runs: list[Run]) -> str:
    """The paper table all runs belong to (``paper.table``), else ``ablation``."""
    tables = {r.paper.get("table") for r in runs}
    return tables.pop() if len(tables) == 1 and None not in tables and next(iter(tables)) in TABLES else "ablation"


def order_runs(runs: list[Run], table: str) -> list[Run]:
    """The paper's row order for its own rows (stable otherwise); sizes ascending in the size table."""
    if table == "size":
        return sorted(runs, key=lambda r: (train_size(r) is None, train_size(r) or 0))
    order = ROW_ORDER.get(table, [])
    return sorted(runs, key=lambda r: order.index(r.paper.get("row")) if r.paper.get("row") in order else len(order))


def differing_values(runs: list[Run]) -> dict[str, list]:
    """Config keys whose values differ between runs (paths and seeds of outputs excluded)."""
    flats = [_flatten(r.config) for r in runs]
    keys = sorted(set().union(*flats)) if flats else []
    skip = ("paths.", "hydra.", "logger.", "callbacks.", "paper.", "ckpt_path")
    out = {}
    for k in keys:
        if k.startswith(skip):
            continue
        vals = [f.get(k, "<unset>") for f in flats]
        if any(v != vals[0] for v in vals[1:]):
            out[k] = vals
    return out


def _cell(v, std: float | None = None, n: int | None = None) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "missing"
    return f"{v:.3f}" if n is None else f"{v:.3f} ± {std:.3f} (n={n})"


def _is_seed(key: str) -> bool:
    """``seed`` or a nested ``*.seed`` (an override's or a flattened config key)."""
    return key.lstrip("+~").split(".")[-1] == "seed"


def _seedless(overrides: list[str]) -> list[str]:
    return [o for o in overrides if not _is_seed(o.split("=", 1)[0])]


def _group_key(run: Run) -> str:
    """What must agree for runs to share a row: the overrides and the configuration, seeds aside."""
    flat = _flatten(run.config)
    config = {k: v for k, v in flat.items() if not _is_seed(k) and not k.startswith(("paths.", "hydra."))}
    return json.dumps([sorted(_seedless(_own_overrides(run))), config], sort_keys=True, default=str)


def group_seeds(runs: list[Run]) -> list[Run]:
    """One row per set of runs that differ only by seed: the mean, sample standard deviation and count over
    the members that completed, per metric (a metric only some logged counts those). A single run stays
    as it is; a set of which no member completed keeps the first member's state."""
    groups: dict[str, list[Run]] = {}
    for r in runs:
        key = "unreadable:" + str(r.path) if r.unreadable is not None else _group_key(r)
        groups.setdefault(key, []).append(r)
    out = []
    for members in groups.values():
        if len(members) == 1:
            out.append(members[0])
            continue
        done = [m for m in members if m.metrics is not None]
        first = members[0]
        row = Run(
            path=first.path,
            name="",
            metrics=None,
            config=first.config,
            overrides=_seedless(first.overrides),
            status=first.status,
            members=members,
        )
        if done:
            row.metrics = {}
            for k in sorted(set().union(*(m.metrics for m in done))):
                vals = [m.metrics.get(k) for m in done]
                vals = [float(v) for v in vals if isinstance(v, int | float) and math.isfinite(v)]
                if vals:
                    row.metrics[k] = statistics.fmean(vals)
                    row.std[k] = statistics.stdev(vals) if len(vals) > 1 else 0.0
                    row.n[k] = len(vals)
        out.append(row)
    _name_runs(out)
    return out


def _seeds(run: Run) -> list[str]:
    return [next((o.split("=", 1)[1] for o in m.overrides if _is_seed(o.split("=", 1)[0])), "?") for m in run.members]


def train_size(run: Run) -> int | None:
    """The number of training source images a run used (``data.train.source.max_images`` or the world's)."""
    data = run.config.get("data", {}) or {}
    src = (data.get("train") or {}).get("source") or {}
    if src.get("max_images"):
        return int(src["max_images"])
    world = data.get("world") or {}
    return int(world["num_images"]) if world.get("num_images") else None


def table_rows(runs: list[Run], columns: list[tuple[str, str]]) -> list[list]:
    """One row per run: its name and a cell per column (a value, ``missing``, ``failed``, ``incomplete`` or
    ``unreadable``)."""
    rows = []
    for r in runs:
        if r.metrics is None:
            rows.append([r.name] + [r.state] * len(columns))
        else:
            rows.append([r.name] + [_cell(r.metrics.get(key), r.std.get(key), r.n.get(key)) for _, key in columns])
    return rows


def transpose(header: list[str], rows: list[list], first: str) -> tuple[list[str], list[list]]:
    """Runs as columns, metrics as rows (the paper's structure / env-map tables)."""
    new_header = [first] + [str(row[0]) for row in rows]
    new_rows = [[label] + [row[j] for row in rows] for j, label in enumerate(header[1:], start=1)]
    return new_header, new_rows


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
        sized = sorted(
            ((train_size(r), r) for r in runs if r.metrics is not None and train_size(r)), key=lambda t: t[0]
        )
        for label, key in columns:
            pts = [(n, r.metrics.get(key), r.std.get(key, 0.0)) for n, r in sized if r.metrics.get(key) is not None]
            if pts:
                ax.errorbar(
                    [p[0] for p in pts],
                    [p[1] for p in pts],
                    yerr=[p[2] for p in pts],
                    marker="o",
                    capsize=3,
                    label=label,
                )
        ax.set_xlabel("training images")
    else:
        width = 0.8 / max(1, len(columns))
        for j, (label, key) in enumerate(columns):
            xs, ys, errs = [], [], []
            for i, r in enumerate(runs):
                v = None if r.metrics is None else r.metrics.get(key)
                if v is not None:  # missing metrics are not drawn as zero-height bars: they are written
                    xs.append(i + j * width)
                    ys.append(v)
                    errs.append(r.std.get(key, 0.0))  # +- one standard deviation over seeds
                elif r.metrics is not None:
                    ax.text(
                        i + j * width, 0, "missing", rotation=90, ha="center", va="bottom", fontsize=7, color="gray"
                    )
            bars = ax.bar(xs, ys, width=width, label=label, yerr=errs, capsize=3)
            ax.bar_label(bars, fmt="%.3f", fontsize=7, padding=1)  # a true 0 reads as 0.000, not as no bar
        for i, r in enumerate(runs):
            if r.metrics is None:
                ax.text(
                    i + width * (len(columns) - 1) / 2,
                    0.02,
                    r.state,
                    rotation=90,
                    ha="center",
                    va="bottom",
                    fontsize=9,
                    color="firebrick",
                )
        ax.set_xticks([i + width * (len(columns) - 1) / 2 for i in range(len(runs))])
        ax.set_xticklabels([r.name for r in runs], rotation=20, ha="right", fontsize=8)
        ax.set_xlim(-0.6, len(runs) - 0.4 + width * (len(columns) - 1))
    values = [r.metrics.get(k) for r in runs if r.metrics for _, k in columns if r.metrics.get(k) is not None]
    ax.set_ylim(0, max([1.0, *values]) * 1.08)  # scores: mAP, IoU, match rate in [0, 1]
    ax.set_ylabel("score")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format=Path(path).suffix.lstrip(".") or "png", dpi=110)
    write_bytes(path, buffer.getbuffer())
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """The ``vusnet-compare`` entry point (exit status 0; the table goes to stdout)."""
    compare(argv)


def compare(argv: list[str] | None = None) -> str:
    """Run the comparison for a command line; return the markdown table."""
    ap = argparse.ArgumentParser(prog="vusnet-compare", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run folders or sweep folders")
    ap.add_argument("--table", default="auto", choices=["auto", *sorted(TABLES)])
    ap.add_argument("--metrics", default="", help="comma-separated metric keys (overrides --table columns)")
    ap.add_argument("--out", default="", help="folder for compare.csv / compare.png (default: the first argument)")
    ap.add_argument(
        "--per-seed", action="store_true", help="one row per run (default: runs differing only by seed share a row)"
    )
    args = ap.parse_args(argv)
    runs = find_runs(args.runs)
    if not args.per_seed:
        runs = group_seeds(runs)
    table = pick_table(runs) if args.table == "auto" else args.table
    runs = order_runs(runs, table)
    columns = [(k, k) for k in args.metrics.split(",") if k] if args.metrics else TABLES[table]
    header = [FIRST_HEADER[table]] + [label for label, _ in columns]
    rows = table_rows(runs, columns)
    if table == "size":
        header.insert(1, "train images")
        for row, r in zip(rows, runs, strict=True):
            row.insert(1, train_size(r) or "missing")
    csv_header, csv_rows = list(header), [list(row) for row in rows]
    if table in TRANSPOSED and not args.metrics:
        header, rows = transpose(header, rows, FIRST_HEADER[table])
    text = markdown(header, rows)
    print(f"table: {table}\n")
    print(text)
    problems = [r for r in runs if r.state != "completed"]
    if problems:
        print("\nruns without metrics:")
        for r in problems:
            why = r.unreadable or r.status.get("error")
            why = why or ("no status.json" if not r.status else f"status {r.status.get('status')}")
            print(f"  {r.name}: {r.state} ({why}) {r.path}")
    grouped = [r for r in runs if r.members]
    if grouped:
        print("\nrows over seeds (mean ± sample std over the completed runs, n of them):")
        for r in grouped:
            done = sum(m.metrics is not None for m in r.members)
            print(f"  {r.name}: seeds {', '.join(_seeds(r))}; {done} of {len(r.members)} completed")
    over = [(r, o) for r, o in differing_overrides(runs) if o]
    if over:
        print("\noverrides that differ between these runs:")
        for r, o in over:
            print(f"  {r.name}: {' '.join(o)}")
    diff = differing_values(runs)
    if diff:
        print("\nsettings that differ between these runs:")
        for k, vals in diff.items():
            print(f"  {k}: " + " | ".join(f"{r.name}={v}" for r, v in zip(runs, vals, strict=True)))
    out = Path(args.out) if args.out else Path(args.runs[0])
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / "compare.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(csv_header + ["status", "path"])
        for row, r in zip(csv_rows, runs, strict=True):
            w.writerow(row + [r.state, str(r.path)])
    plot(runs, columns, table, out / "compare.png")
    print(f"\nwrote {out / 'compare.csv'} and {out / 'compare.png'}")
    return text


if __name__ == "__main__":
    main()
