"""``vusnet-bench pipeline``: training samples per second per DataLoader worker, per stage, at the real resolution.

The source is an ApolloCar3D-format tree at ApolloCar3D's 3384 x 2710 with JPEG images: ``root=`` (e.g. the
real dataset; ``split=``), or by default a synthetic world written once at that resolution with about
``cars`` cars per image (``outputs/cache/bench_pipeline``; building it takes ~25 s per image). Each sample
goes the way of a training sample (:class:`datamodules.augmented.AugmentedDataset`): read + decode, resize
to the training size, scene set-up, render (z-buffer of every car), edit, people (``augment=vus_vhi``),
labels of every car, transform, tensors, collate (``datamodules.augmented.PIPELINE_STAGES``); edits are
made at the training size (as ``data=synthetic`` does; ``data=apollocar3d`` edits at 1692x1355 and resizes).

Measured, for each training size and augment config, in this process with one torch and one OpenCV thread
(= one worker core): ``passes`` timed passes over ``epochs`` epochs of the tree (a new edit draw per
epoch), after one untimed warm-up pass (numba compilation, model caches: what persistent workers keep).
Throughput = samples / wall time of a pass (median over passes); stage times = mean per sample within a
pass (median over passes). Variants of a configuration run their passes in turn, so drift in the machine's
load hits them alike, and speed-ups are medians of per-round ratios: ``compare_decode=true`` adds the
full-resolution decode (``reduced_decode=false``); ``baseline=DIR`` adds another source tree of the
project (e.g. the code before a change, with this file copied in), run by :func:`serve` in a subprocess
with the full decode. Every variant's labels (all target tensors but the image) are compared by digest.
``workers=1,2``
then times a DataLoader (``datamodules.datamodule.WorkerLoader``, batch ``batch_size``) with that many
worker processes over the same samples (wall time of a second pass; persistent workers), for the scaling;
``compare_handoff=true`` times, in turn with it, the hand-off of the code before (float32 image and
full-frame masks through the worker queue, instead of the uint8 image and packed masks).

Options (``key=value``): ``root``, ``split`` (train), ``images`` (8), ``cars`` (10), ``sizes``
(``1333x1068,846x677``), ``augments`` (``none,vus,vus_vhi``), ``epochs`` (2), ``passes`` (3), ``workers``
(``1,2``; empty: none), ``batch_size`` (2), ``compare_decode`` (true), ``baseline``, ``seed`` (0),
``compare_handoff`` (true), ``out`` (JSON).
:func:`run` takes the same as keyword arguments and returns the result dict.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from augment.camera import APOLLO_IMAGE_SIZE
from vusnet.bench.common import median, parse_kv, print_table, write_json
from vusnet.paths import CONF_DIR, OUTPUTS_DIR

#: The GPU figure the throughput is compared with (images/s a data pipeline must sustain).
GPU_REFERENCE = {
    "images_per_s": 16 / 0.261,
    "per_gpu_images_per_s": 2 / 0.261,
    "source": (
        "detectron2 MODEL_ZOO.md, COCO Mask R-CNN R50-FPN 1x (mask_rcnn_R_50_FPN_1x): train time 0.261 s/iter "
        "at 16 images/iter (IMS_PER_BATCH, Base-RCNN-FPN.yaml) on 8 V100 = 61 images/s, 7.7 per V100 "
        "(COCO images resized to short side 640-800, max 1333)"
    ),
}


def augment_edit(name: str) -> dict | None:
    """The ``edit`` settings of ``conf/augment/<name>.yaml`` with its ``defaults`` applied (None: no edits)."""
    from omegaconf import OmegaConf

    path = CONF_DIR / "augment" / f"{name}.yaml"
    if not path.is_file():
        raise SystemExit(f"augments: no config {path}")
    cfg = OmegaConf.load(path)
    merged = OmegaConf.create({})
    for item in cfg.get("defaults", []):
        if item != "_self_":
            base = augment_edit(str(item))
            merged = OmegaConf.merge(merged, {"edit": base})
    own = {k: v for k, v in cfg.items() if k != "defaults"}
    merged = OmegaConf.merge(merged, own)
    edit = OmegaConf.to_container(merged).get("edit")
    return None if edit is None else dict(edit)


def bench_world(images: int, cars: int, seed: int = 0, cache_root: Path | None = None, workers: int = 1) -> Path:
    """A synthetic ApolloCar3D-format tree at 3384 x 2710 (JPEG, quality 95), ``cars`` +- 1 cars per image,
    every image in the train split; built once (by ``workers`` processes, the same world whatever their
    number) and cached."""
    from datamodules.synthetic import ensure_world

    settings = {
        "num_images": int(images),
        "num_test_images": 0,
        "resolution": APOLLO_IMAGE_SIZE,
        "cars_per_image": (max(1, cars - 1), cars + 1),
        "val_fraction": 0.0,
        "seed": int(seed),
        "workers": int(workers),
    }
    return Path(ensure_world(settings, cache_root=cache_root or OUTPUTS_DIR / "cache" / "bench_pipeline"))


def make_dataset(root, split: str, size, augment: str, seed: int = 0, reduced_decode: bool = True):
    """The training dataset of one configuration: edits at ``size``, no flips (the paper's setting)."""
    from datamodules.augmented import ApolloSceneSource, AugmentedDataset
    from datamodules.transforms import TrainTransform

    source = ApolloSceneSource(root, split=split, size=size, reduced_decode=reduced_decode)
    return AugmentedDataset(source, edit=augment_edit(augment), seed=seed, transform=TrainTransform(size=size))


def _keys(dataset, epochs: int) -> list[tuple[int, int]]:
    return [(e, i) for e in range(1, epochs + 1) for i in range(len(dataset))]


def _one_pass(dataset, keys, batch_size: int) -> tuple[float, dict[str, float], list]:
    """Wall ms of the pass, mean ms per sample of each stage, and the (image, target) pairs."""
    from datamodules import sample as samples
    from datamodules.augmented import PIPELINE_STAGES
    from datamodules.sample import to_tensors

    # What workers run in a fit (packed masks, cut by to_tensors itself); a baseline tree from before has
    # the plain collate, or packs in the collate.
    collate = getattr(samples, "collate_packed", samples.collate)
    packed = {"packed": True} if "packed" in inspect.signature(to_tensors).parameters else {}

    sums = dict.fromkeys(PIPELINE_STAGES, 0.0)
    items = []
    t_pass = time.perf_counter()
    batch = []
    for key in keys:
        sample = dataset.sample(*key, timings=sums)
        t = time.perf_counter()
        items.append(to_tensors(sample, keep_categories=dataset.keep_categories, **packed))
        sums["tensors"] += (time.perf_counter() - t) * 1e3
        batch.append(items[-1])
        if len(batch) == batch_size:
            t = time.perf_counter()
            collate(batch)
            sums["collate"] += (time.perf_counter() - t) * 1e3
            batch = []
    wall = (time.perf_counter() - t_pass) * 1e3
    return wall, {k: v / len(keys) for k, v in sums.items()}, items


def _mean_abs_diff_grey(a, b) -> float:
    """Mean absolute difference of two images in grey levels (uint8 tensors, or float in [0, 1] from a
    baseline whose datasets still handed on float images)."""
    import torch

    a, b = (x.float() if x.dtype == torch.uint8 else x.float() * 255 for x in (a, b))
    return float((a - b).abs().mean())


def _digest(items) -> str:
    """SHA-1 of every label of a pass's samples (targets without the pixels), for comparing variants."""
    from datamodules import sample

    h = hashlib.sha1()
    for _, t in items:
        t = sample.unpack_masks(t) if hasattr(sample, "unpack_masks") else t  # the same labels, packed or not
        for k in sorted(t):
            if hasattr(t[k], "numpy"):
                h.update(k.encode())
                h.update(t[k].numpy().tobytes())
    return h.hexdigest()


class Variant:
    """One way of making the samples of a configuration, timed pass by pass in this process."""

    def __init__(self, name: str, dataset, keys, batch_size: int):
        self.name, self.dataset, self.keys, self.batch_size = name, dataset, keys, batch_size
        self.items = None

    def warm_up(self) -> None:
        _one_pass(self.dataset, self.keys[: len(self.dataset)], self.batch_size)

    def timed_pass(self) -> dict:
        wall, stages, items = _one_pass(self.dataset, self.keys, self.batch_size)
        return {
            "wall_ms": wall,
            "stages": stages,
            "digest": _digest(items),
            "cars": float(np.mean([int((t["labels"] > 0).sum()) for _, t in items])),
            "uncommon": float(np.mean([int((t["labels"] == 2).sum()) for _, t in items])),
            "pixels": [a for a, _ in items[:4]],
        }


class BaselineVariant:
    """The same measurement made by another source tree (``baseline=DIR``, e.g. the code before a change) in
    a persistent subprocess, so its passes interleave with this process's under the same machine load."""

    def __init__(self, code_dir: str, spec: dict):
        env = dict(os.environ, PYTHONPATH=str(code_dir), OMP_NUM_THREADS="1")
        cmd = [sys.executable, "-c", "from vusnet.bench.pipeline import serve; serve()"]
        self.proc = subprocess.Popen(
            cmd, cwd=code_dir, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        self.name, self.spec = "baseline", spec

    def _ask(self, op: str) -> dict:
        self.proc.stdin.write(json.dumps({"op": op, **self.spec}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"baseline process in {self.proc.args} ended (exit {self.proc.poll()})")
        return json.loads(line)

    def warm_up(self) -> None:
        self._ask("warm_up")

    def timed_pass(self) -> dict:
        return self._ask("pass")

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def serve() -> None:
    """Baseline subprocess: one JSON request per stdin line (``op`` warm_up | pass and the configuration),
    one JSON answer per stdout line. Everything else it prints goes to stderr."""
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    out, sys.stdout = sys.stdout, sys.stderr
    variants: dict[str, Variant] = {}
    for line in sys.stdin:
        req = json.loads(line)
        key = json.dumps({k: v for k, v in req.items() if k != "op"}, sort_keys=True)
        if key not in variants:
            ds = make_dataset(req["root"], req["split"], tuple(req["size"]), req["augment"], req["seed"], False)
            variants[key] = Variant("baseline", ds, _keys(ds, req["epochs"]), req["batch_size"])
        v = variants[key]
        if req["op"] == "warm_up":
            v.warm_up()
            answer = {}
        else:
            answer = v.timed_pass()
            answer.pop("pixels")
        out.write(json.dumps(answer) + "\n")
        out.flush()


def time_variants(variants, passes: int) -> dict[str, dict]:
    """Warm every variant up, then ``passes`` rounds of one timed pass each, interleaved; medians per variant."""
    for v in variants:
        v.warm_up()
    runs: dict[str, list[dict]] = {v.name: [] for v in variants}
    for _ in range(passes):
        for v in variants:
            runs[v.name].append(v.timed_pass())
    out = {}
    for name, rs in runs.items():
        n = len(variants[0].keys)  # the first variant is always this process's own
        rates = [1e3 * n / r["wall_ms"] for r in rs]
        out[name] = {
            "samples": n,
            "samples_per_s": median(rates),
            "samples_per_s_all": rates,
            "ms_per_sample": median([r["wall_ms"] / n for r in rs]),
            "stages_ms": {k: median([r["stages"][k] for r in rs]) for k in rs[0]["stages"]},
            "cars_per_sample": rs[-1]["cars"],
            "uncommon_per_sample": rs[-1]["uncommon"],
            "label_digest": rs[-1]["digest"],
            "_pixels": rs[-1].get("pixels"),
            "_rates": rates,
        }
    return out


class FloatImages:
    """A dataset's samples with the image as float32 in [0, 1], as the datasets handed them on before uint8
    images (the ``handoff=before`` rows: with :func:`datamodules.sample.collate`, full masks too)."""

    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key):
        import torch

        image, target = self.dataset[key]
        return (image.float().div_(255.0) if image.dtype == torch.uint8 else image), target


#: How samples cross the worker queue: ``now`` = uint8 image and packed masks (what a fit's workers hand
#: on); ``before`` = float32 image and full-frame masks (the code before either).
HANDOFFS = ("now", "before")


def time_workers(dataset, keys, workers: int, batch_size: int, handoff: str = "now") -> dict:
    """Samples/s of a DataLoader with ``workers`` processes (second pass; the first warms them up).

    ``handoff`` (:data:`HANDOFFS`): ``now`` hands on packed masks, cut by the dataset itself, as
    ``VUSDataModule``'s workers do in a fit (their unpacking runs on the training device after the
    transfer and is not timed here);
    ``before`` the float32 image and full masks, through :class:`FloatImages`.
    """
    import torch

    from datamodules import sample
    from datamodules.datamodule import WorkerLoader, _worker_init

    collate = sample.collate
    source, was_packed = dataset, getattr(dataset, "packed", None)
    if was_packed is not None:
        source.packed = handoff == "now"  # the dataset cuts the packed masks itself, as in a fit
    if handoff == "now":
        collate = getattr(sample, "collate_packed", collate)  # plain in a baseline tree from before
    else:
        dataset = FloatImages(dataset)
    loader = WorkerLoader(
        dataset,
        batch_size=batch_size,
        sampler=keys,
        num_workers=workers,
        collate_fn=collate,
        persistent_workers=True,
        worker_init_fn=_worker_init,
    )
    rates = []
    try:
        for p in range(2):
            t = time.perf_counter()
            n = sum(len(images) for images, _ in loader)
            if p:
                rates.append(n / (time.perf_counter() - t))
    finally:
        del loader
        if was_packed is not None:  # as it was, also when the pass failed
            source.packed = was_packed
    torch.set_num_threads(1)
    return {"workers": workers, "samples_per_s": rates[0], "samples_per_s_per_worker": rates[0] / workers}


def worker_rows(dataset, keys, workers: int, batch_size: int, rounds: int, compare: bool) -> list[dict]:
    """:func:`time_workers` rows of ``workers`` processes, ``rounds`` times (median), handoffs taking turns
    when ``compare`` (then the ``now`` row has ``speedup``: the median of per-round ratios)."""
    handoffs = HANDOFFS if compare else HANDOFFS[:1]
    rates: dict[str, list[float]] = {h: [] for h in handoffs}
    for _ in range(max(1, rounds)):
        for h in handoffs:
            rates[h].append(time_workers(dataset, keys, workers, batch_size, h)["samples_per_s"])
    rows = []
    for h in handoffs:
        rate = median(rates[h])
        row = {"workers": workers, "handoff": h, "samples_per_s": rate, "samples_per_s_per_worker": rate / workers}
        if h == "now" and compare:
            row["speedup"] = median([a / b for a, b in zip(rates["now"], rates["before"], strict=True)])
        rows.append(row)
    return rows


def _sizes(text: str) -> list[tuple[int, int]]:
    out = []
    for item in str(text).split(","):
        w, _, h = item.strip().partition("x")
        if not h:
            raise SystemExit(f"sizes: expected WxH[,WxH...], got {text!r}")
        out.append((int(w), int(h)))
    return out


def run(
    root: str | None = None,
    split: str = "train",
    images: int = 8,
    cars: int = 10,
    sizes: str = "1333x1068,846x677",
    augments: str = "none,vus,vus_vhi",
    epochs: int = 2,
    passes: int = 3,
    workers: str = "1,2",
    batch_size: int = 2,
    compare_decode: bool = True,
    baseline: str | None = None,
    seed: int = 0,
    compare_handoff: bool = True,
) -> dict:
    """The benchmark (see the module docstring); returns the result dict (what ``out=`` writes)."""
    import cv2
    import torch

    from datamodules.augmented import PIPELINE_STAGES

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    tree = Path(root) if root else bench_world(images, cars, seed)
    result = {
        "root": str(tree),
        "split": split,
        "stages": list(PIPELINE_STAGES),
        "configs": [],
        "comparisons": [],
        "workers": [],
        "baseline": baseline,
        "gpu_reference": GPU_REFERENCE,
        "cpu_count": os.cpu_count(),
        "load_avg_1min_start": os.getloadavg()[0],
    }
    worker_counts = [int(w) for w in str(workers).split(",") if w.strip()]
    for size in _sizes(sizes):
        for aug in [a.strip() for a in str(augments).split(",") if a.strip()]:
            ds = make_dataset(tree, split, size, aug, seed)
            keys = _keys(ds, epochs)
            variants = [Variant("reduced", ds, keys, batch_size)]
            if compare_decode:
                full = make_dataset(tree, split, size, aug, seed, reduced_decode=False)
                variants.append(Variant("full", full, keys, batch_size))
            spec = {"root": str(tree), "split": split, "size": list(size), "augment": aug, "seed": seed}
            if baseline:
                variants.append(BaselineVariant(baseline, {**spec, "epochs": epochs, "batch_size": batch_size}))
            try:
                timed = time_variants(variants, passes)
            finally:
                for v in variants:
                    if isinstance(v, BaselineVariant):
                        v.close()
            ours = timed["reduced"]
            for name, t in timed.items():
                entry = {"size": list(size), "augment": aug, "variant": name}
                entry.update({k: v for k, v in t.items() if not k.startswith("_")})
                result["configs"].append(entry)
                print(f"{size[0]}x{size[1]} {aug} {name}: {t['samples_per_s']:.2f} samples/s", flush=True)
                if name == "reduced":
                    continue
                comp = {
                    "size": list(size),
                    "augment": aug,
                    "against": name,
                    # paired by round: both ran under the same load
                    "speedup": median([a / b for a, b in zip(ours["_rates"], t["_rates"], strict=True)]),
                    "labels_identical": ours["label_digest"] == t["label_digest"],
                }
                if t.get("_pixels") is not None:
                    diffs = [_mean_abs_diff_grey(a, b) for a, b in zip(ours["_pixels"], t["_pixels"], strict=True)]
                    comp["mean_abs_pixel_diff"] = float(np.mean(diffs))
                result["comparisons"].append(comp)
            if size == _sizes(sizes)[0] and aug == "vus":
                for w in worker_counts:
                    for row in worker_rows(ds, keys, w, batch_size, passes, compare_handoff):
                        result["workers"].append({"size": list(size), "augment": aug, **row})
    result["load_avg_1min_end"] = os.getloadavg()[0]
    return result


def report(result: dict) -> None:
    """Print the tables of a :func:`run` result."""
    stages = result["stages"]
    rows = []
    for c in result["configs"]:
        rows.append(
            [f"{c['size'][0]}x{c['size'][1]}", c["augment"], c["variant"], round(c["cars_per_sample"], 1)]
            + [c["stages_ms"][s] for s in stages]
            + [c["ms_per_sample"], c["samples_per_s"]]
        )
    print(f"\nsource: {result['root']} [{result['split']}], one core (1 torch + 1 OpenCV thread), ms per sample")
    print("variants: reduced = this code (reduced JPEG decode); full = this code, full decode", end="")
    print(f"; baseline = {result['baseline']} (full decode)" if result.get("baseline") else "")
    print_table(["size", "augment", "variant", "cars", *stages, "total ms", "samples/s"], rows)
    if result["comparisons"]:
        print("\nreduced (this code) against the others, same run, passes interleaved:")
        print_table(
            ["size", "augment", "against", "speed-up", "labels identical", "mean |pixel diff|"],
            [
                [
                    f"{c['size'][0]}x{c['size'][1]}",
                    c["augment"],
                    c["against"],
                    c["speedup"],
                    str(c["labels_identical"]),
                    c.get("mean_abs_pixel_diff", "-"),
                ]
                for c in result["comparisons"]
            ],
        )
    if result["workers"]:
        print(f"\nDataLoader scaling ({result['cpu_count']} cores on the machine; handoff: {', '.join(HANDOFFS)}):")
        print_table(
            ["size", "augment", "workers", "handoff", "samples/s", "per worker", "speed-up"],
            [
                [
                    f"{w['size'][0]}x{w['size'][1]}",
                    w["augment"],
                    w["workers"],
                    w.get("handoff", "now"),
                    w["samples_per_s"],
                    w["samples_per_s_per_worker"],
                    w.get("speedup", "-"),
                ]
                for w in result["workers"]
            ],
        )
    g = result["gpu_reference"]
    print(
        f"\nGPU reference: {g['per_gpu_images_per_s']:.1f} images/s per GPU ({g['source']}); load average "
        f"{result['load_avg_1min_start']:.1f} -> {result['load_avg_1min_end']:.1f}"
    )


DEFAULTS = {
    "root": "",
    "split": "train",
    "images": 8,
    "cars": 10,
    "sizes": "1333x1068,846x677",
    "augments": "none,vus,vus_vhi",
    "epochs": 2,
    "passes": 3,
    "workers": "1,2",
    "batch_size": 2,
    "compare_decode": True,
    "baseline": "",
    "seed": 0,
    "compare_handoff": True,
    "out": "",
}


def main(argv: list[str]) -> dict:
    args = parse_kv(argv, DEFAULTS)
    out = args.pop("out") or None
    args["root"] = args["root"] or None
    args["baseline"] = args["baseline"] or None
    result = run(**args)
    report(result)
    write_json(result, "pipeline", out)
    return result


__all__ = ["GPU_REFERENCE", "augment_edit", "bench_world", "main", "make_dataset", "report", "run"]
