"""``vusnet-parts``: annotate CAD models with parts and hinges, draw contact sheets, check annotations.

A Hydra app (``conf/parts.yaml``); the leading word is short for ``command=``, so ``--help``,
``--cfg job``, ``hydra.run.dir=`` and ``-m`` sweeps work as with the other commands::

    vusnet-parts annotate models_dir=DIR|FILE out=DIR [overrides=DIR] [seed=0] [keep_failed=false]
    vusnet-parts show models_dir=DIR parts_dir=DIR out=sheet.png [size=256] [per_sheet=16]
    vusnet-parts check models_dir=DIR parts_dir=DIR [timing=true]

``annotate`` writes ``<out>/<model>.json`` (``vusnet-parts/1``). A correction file
``<model>.override.json`` (in ``overrides``, default ``out``) is applied on every run, so corrections
survive re-annotation. Each file carries its quality record (``checks``); a model that cannot be
annotated or fails its checks gets no file and is listed at the end (exit 1). ``check`` prints one
line per model and a summary, and exits 1 if any check fails.
Models are ApolloCar3D ``.json`` or ``.pkl`` files.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from vusnet.paths import CONF_DIR

USAGE = __doc__


def _require(a: dict, command: str, *keys: str) -> None:
    missing = [k for k in keys if a.get(k) in (None, "")]
    if missing:
        raise SystemExit(f"{command}: {' and '.join(f'{k}=' for k in missing)} required")


def _model_files(path: str) -> list[Path]:
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise SystemExit(f"models_dir={path}: no such file or directory")
    files = sorted(f for f in p.iterdir() if f.suffix in (".json", ".pkl") and not f.name.endswith(".override.json"))
    if not files:
        raise SystemExit(f"models_dir={path}: no .json or .pkl car models")
    return files


def _annotate_one(f: Path, overrides: Path, seed: int):
    """Read, annotate and check one model file: ``(name, outcome, note)``. Raises what reading the model
    or its override file raises; the batch reports it for this model only."""
    from augment.annotate import annotate_checked
    from augment.parts import apply_override, load_override
    from datamodules.apollocar3d import load_car_model

    model = load_car_model(f)
    ov = overrides / f"{model.name}.override.json"
    correct = None
    if ov.exists():
        data = load_override(ov)

        def correct(ann):
            return apply_override(ann, data, str(ov), len(model.faces))

    outcome = annotate_checked(model.vertices, model.faces, model.name, model.car_type, seed=seed, correct=correct)
    return model.name, outcome, f"  override {ov.name}" if ov.exists() else ""


def annotate(a: dict) -> int:
    """Annotate every model; a model that fails (unreadable, no frame, or failing its checks) is reported
    with its reason and gets no file (a stale file from an earlier run is removed, so training never
    edits it with wrong parts) unless ``keep_failed=true``; the others are written. Exit 1 if any failed."""
    from augment.parts import PartAnnotationError, save_parts
    from datamodules.apollocar3d import ApolloDataError

    _require(a, "annotate", "models_dir", "out")
    out = Path(a["out"])
    overrides = Path(a["overrides"]) if a["overrides"] else out
    files = _model_files(a["models_dir"])
    failed: list[tuple[str, str]] = []
    for f in files:
        target = out / f"{f.stem}.json"
        try:
            name, outcome, note = _annotate_one(f, overrides, a["seed"])
        except (PartAnnotationError, ApolloDataError, OSError) as e:
            reason = f"{type(e).__name__}: {e}"
        except Exception as e:  # an annotator bug on one model must not stop the batch
            reason = f"(annotator error) {type(e).__name__}: {e}"
        else:
            target = out / f"{name}.json"
            ann, reason = outcome.annotation, outcome.reason
            if ann is not None:
                kind = "tailgate" if outcome.info["tailgate"] else "trunk lid"
                doors = "4" if outcome.info["four_doors"] else "2"
                verdict = "ok  " if outcome.ok else "FAIL"
                parts = f"{len(ann.parts):2d} parts ({kind}, {doors} doors)"
                print(f"{name:28s} {verdict} {outcome.seconds:5.2f} s  {parts}{note}")
                for p in outcome.result.problems:
                    print(f"    - {p}")
                if outcome.ok or a["keep_failed"]:
                    save_parts(ann, target)
            if outcome.ok:
                continue
        failed.append((f.stem, reason))
        if not a["keep_failed"] and target.exists():
            target.unlink()
            reason += f" (removed the stale {target.name})"
        print(f"{f.stem:28s} FAIL  {reason}")
    print(f"{len(files) - len(failed)}/{len(files)} models annotated, {len(failed)} failed")
    for name, reason in failed:
        print(f"  {name}: {reason}")
    if failed and not a["keep_failed"]:
        print("  (no annotation file written for these; keep_failed=true writes them for inspection)")
    return 1 if failed else 0


def show(a: dict) -> int:
    from augment.annotate import render_sheet
    from augment.io import write_image
    from augment.parts import load_parts
    from datamodules.apollocar3d import load_car_model

    _require(a, "show", "models_dir", "parts_dir")
    a = {**a, "out": a["out"] or "sheet.png"}
    items = []
    for f in _model_files(a["models_dir"]):
        model = load_car_model(f)
        pf = Path(a["parts_dir"]) / f"{model.name}.json"
        ann = load_parts(pf, len(model.faces)) if pf.exists() else None
        items.append((model.name if ann else f"{model.name} (no parts)", model.vertices, model.faces, ann))
    out = Path(a["out"])
    out.parent.mkdir(parents=True, exist_ok=True)
    chunks = [items[i : i + a["per_sheet"]] for i in range(0, len(items), a["per_sheet"])]
    for k, chunk in enumerate(chunks):
        path = out if len(chunks) == 1 else out.with_name(f"{out.stem}_{k:03d}{out.suffix}")
        write_image(path, render_sheet(chunk, a["size"]), rgb=False)
        print(f"wrote {path} ({len(chunk)} models)")
    return 0


def check(a: dict) -> int:
    from augment.annotate import annotate_mesh, check_annotation
    from augment.parts import PartAnnotationError, load_parts
    from datamodules.apollocar3d import load_car_model

    _require(a, "check", "models_dir", "parts_dir")
    failed, total, times = [], 0, []
    for f in _model_files(a["models_dir"]):
        model = load_car_model(f)
        total += 1
        try:
            ann = load_parts(Path(a["parts_dir"]) / f"{model.name}.json", len(model.faces))
        except PartAnnotationError as e:
            print(f"{model.name:28s} FAIL  {e}")
            failed.append(model.name)
            continue
        r = check_annotation(ann, model.vertices, model.faces)
        fig = r.figures
        mirror = min((v["matched"] for v in fig["mirror"].values()), default=float("nan"))
        ratio = max((abs(v["area_ratio"] - 1) for v in fig["mirror"].values()), default=float("nan"))
        hinge = max(fig["hinge_on_boundary"].values(), default=0.0)
        out = min((v["free_edge_out_m"] for v in fig["opens_outward"].values()), default=float("nan"))
        pen = max((v["penetration"] for v in fig["opens_outward"].values()), default=0.0)
        sym = fig["symmetric"].values()
        offset = max((v["centroid_offset_m"] for v in sym), default=0.0)
        sym_ratio = max((abs(v["area_ratio"] - 1) for v in sym), default=0.0)
        own = min((v["own_half"] for v in fig["confined"].values()), default=float("nan"))
        line = (
            f"{model.name:28s} {'ok  ' if r.ok else 'FAIL'}  parts {fig['present']['parts']:2d}  "
            f"shared {fig['disjoint']['shared_faces']}  mirror min-matched {mirror:.2f} max|area-1| {ratio:.2f}  "
            f"hinge<= {hinge * 100:.1f} cm  open45 min-out {out:+.2f} m max-pen {pen:.1%}  "
            f"symmetric<= {offset * 100:.1f} cm |area-1|<= {sym_ratio:.2f}  lids in own half >= {own:.0%}"
        )
        if a["timing"]:
            t0 = time.perf_counter()
            annotate_mesh(model.vertices, model.faces, model.name, model.car_type)
            times.append(time.perf_counter() - t0)
            line += f"  annotate {times[-1]:.2f} s"
        print(line)
        for p in r.problems:
            print(f"    - {p}")
        if not r.ok:
            failed.append(model.name)
    summary = f"{total - len(failed)}/{total} models pass"
    if times:
        summary += f"; annotate time max {max(times):.2f} s, mean {sum(times) / len(times):.2f} s (limit 2 s)"
        if max(times) > 2.0:
            summary += " -- TOO SLOW"
    print(summary)
    return 1 if failed or (times and max(times) > 2.0) else 0


COMMANDS = {"annotate": annotate, "show": show, "check": check}


@hydra.main(config_path=str(CONF_DIR), config_name="parts", version_base="1.3")
def run(cfg: DictConfig) -> None:
    a = OmegaConf.to_container(cfg, resolve=True)
    if a["command"] not in COMMANDS:
        raise SystemExit(f"command={a['command']}: expected one of {', '.join(COMMANDS)}\n{USAGE}")
    raise SystemExit(COMMANDS[a["command"]](a))


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in COMMANDS:
        argv = [f"command={argv[0]}"] + argv[1:]
    sys.argv = [sys.argv[0]] + argv
    run()


if __name__ == "__main__":
    main()
