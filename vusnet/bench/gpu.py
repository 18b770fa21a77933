"""``vusnet-bench gpu`` (``make gpu-check``): does on-the-fly augmentation keep a GPU busy with the paper's model?

On a CUDA machine it trains the paper's network (``vusnet.models.VUSMaskRCNN``: two frozen ResNet50-FPN,
concat fusion, every head) at 1333x1068 in bfloat16 for ``steps`` steps, fed by a DataLoader of
``workers`` processes that edit every sample on the fly (``augment=vus``) from a 3384x2710 JPEG tree (the
``vusnet-bench pipeline`` world, built once with every core, or ``root=``). SGD as in the paper (lr 0.002,
momentum 0.9, wd 1e-4, linear warm-up). The backbones are random unless ``weights=`` names a local
torchvision detection state dict: the check is about throughput and that the heads learn, not accuracy.

Reported (after ``warmup`` steps): median step time (forward + backward + SGD, synchronised), images/s over
the wall time, peak GPU memory (``torch.cuda.max_memory_allocated``), the fraction of the wall time spent
waiting for the next batch, and the loss over the first and last fifth of the steps (``loss_went_down``).
The loop stops early at ``time_limit_s`` (default 300 s) so the whole check stays within 8 minutes.

Without a GPU it prints that there is none and returns ``{"gpu": False}`` (exit status 0). ``device=cpu``
runs the same loop on the CPU (with e.g. ``backbone=resnet18 size=160x128 steps=3 workers=1``: a test of the
loop, not a measurement).

Options (``key=value``): ``steps`` (300), ``warmup`` (20), ``workers`` (8), ``batch_size`` (2), ``size``
(1333x1068), ``augment`` (vus), ``root``, ``images`` (32), ``cars`` (10), ``backbone`` (resnet50), ``weights``,
``precision`` (bf16-mixed | bf16-autocast | 16-mixed | 32), ``time_limit_s`` (300), ``device`` (cuda),
``seed`` (0), ``out``.

``bf16-mixed`` is the network's own ``mixed_precision=bf16`` (:mod:`vusnet.models.precision`): backbones,
the RPN's conv and the RoI heads compute in bfloat16, anchors, proposals, boxes and losses in float32.
``bf16-autocast`` puts the whole forward under ``torch.autocast`` instead, as Lightning's ``bf16-mixed``
does: torchvision then makes the anchors in the features' dtype, so proposals and boxes are bfloat16,
whose 8-bit mantissa puts coordinates between 1024 and 2048 pixels on an 8-pixel grid.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from pathlib import Path

from vusnet.bench.common import median, parse_kv, print_table, write_json

DEFAULTS = {
    "steps": 300,
    "warmup": 20,
    "workers": 8,
    "batch_size": 2,
    "size": "1333x1068",
    "augment": "vus",
    "root": "",
    "images": 32,
    "cars": 10,
    "backbone": "resnet50",
    "weights": "",
    "precision": "bf16-mixed",
    "time_limit_s": 300.0,
    "device": "cuda",
    "seed": 0,
    "out": "",
}
#: precision -> (dtype of a whole-forward autocast, the network's ``mixed_precision``)
_PRECISIONS = {
    "bf16-mixed": (None, "bf16"),
    "bf16-autocast": ("bfloat16", "off"),
    "16-mixed": ("float16", "off"),
    "32": (None, "off"),
}


def no_gpu_reason(device: str) -> str | None:
    """Why the check cannot run on ``device`` (None: it can)."""
    import torch

    if device == "cuda" and not torch.cuda.is_available():
        return "no GPU: torch.cuda.is_available() is False (CPU-only build or no CUDA device); nothing was run"
    return None


def _loader(dataset, workers: int, batch_size: int, seed: int, pin: bool):
    import torch

    from datamodules.augmented import EpochIndexSampler
    from datamodules.datamodule import WorkerLoader, _worker_init
    from datamodules.sample import collate, collate_packed

    dataset.packed = workers > 0  # workers cut packed masks, as VUSDataModule's workers in a fit
    return WorkerLoader(
        dataset,
        batch_size=batch_size,
        sampler=EpochIndexSampler(len(dataset), shuffle=True, seed=seed),
        num_workers=workers,
        collate_fn=collate_packed if workers > 0 else collate,  # as VUSDataModule's workers in a fit
        pin_memory=pin,
        persistent_workers=workers > 0,
        prefetch_factor=4 if workers > 0 else None,
        worker_init_fn=_worker_init if workers > 0 else None,
        generator=torch.Generator().manual_seed(seed),
    )


def _batches(loader):
    """Endless batches over epochs (the sampler's epoch advances: new edits every epoch)."""
    epoch = 0
    while True:
        loader.sampler.set_epoch(epoch)
        yield from loader
        epoch += 1


def _to(device, images, targets):
    """The batch on ``device``: uint8 images and packed masks cross, the masks are unpacked there (what
    ``VUSDataModule.on_after_batch_transfer`` does in a fit)."""
    from datamodules.sample import unpack_masks

    images = [im.to(device, non_blocking=True) for im in images]
    keys = ("boxes", "labels", "masks", "part_masks", "states", "packed_masks", "packed_part_masks")
    moved = []
    for t in targets:
        d = {k: t[k].to(device, non_blocking=True) for k in keys if k in t}
        d.update({k: t[k] for k in ("packed_windows", "packed_size") if k in t})
        moved.append(unpack_masks(d))
    return images, moved


def run(
    steps: int = 300,
    warmup: int = 20,
    workers: int = 8,
    batch_size: int = 2,
    size: str = "1333x1068",
    augment: str = "vus",
    root: str | None = None,
    images: int = 32,
    cars: int = 10,
    backbone: str = "resnet50",
    weights: str | None = None,
    precision: str = "bf16-mixed",
    time_limit_s: float = 300.0,
    device: str = "cuda",
    seed: int = 0,
) -> dict:
    """The check (see the module docstring); returns the result dict."""
    import torch

    reason = no_gpu_reason(device)
    if reason is not None:
        return {"gpu": False, "reason": reason}
    if precision not in _PRECISIONS:
        raise SystemExit(f"precision: expected one of {sorted(_PRECISIONS)}, got {precision!r}")
    dtype, mixed_precision = _PRECISIONS[precision]
    from vusnet.bench.pipeline import bench_world, make_dataset
    from vusnet.models import VUSMaskRCNN

    t_start = time.perf_counter()
    w, _, h = size.partition("x")
    width, height = int(w), int(h)
    tree = Path(root) if root else bench_world(images, cars, seed, workers=os.cpu_count() or 1)
    t_world = time.perf_counter() - t_start
    dataset = make_dataset(tree, "train", (width, height), augment, seed)
    dev = torch.device(device)
    torch.manual_seed(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random backbones without weights= are expected here
        model = VUSMaskRCNN(
            backbone=backbone,
            backbones="two_frozen",
            fusion="concat",
            min_size=height,
            max_size=width,
            weights=weights or None,
            mixed_precision=mixed_precision,
        ).to(dev)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(params, lr=0.002, momentum=0.9, weight_decay=1e-4)
    warm_iters = max(1, min(1000, steps // 3))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: min(1.0, 0.001 + (1 - 0.001) * i / warm_iters))
    scaler = torch.amp.GradScaler(dev.type, enabled=precision == "16-mixed")
    cuda = dev.type == "cuda"
    if cuda:
        torch.cuda.reset_peak_memory_stats(dev)
    loader = _loader(dataset, workers, batch_size, seed, pin=cuda)
    batches = _batches(loader)
    step_ms, wait_ms, losses = [], [], []
    t_loop = wall_start = time.perf_counter()
    stopped_early = False
    for step in range(steps):
        if step == warmup:
            wall_start = time.perf_counter()
        t0 = time.perf_counter()
        imgs, tgts = next(batches)
        t1 = time.perf_counter()
        imgs, tgts = _to(dev, imgs, tgts)
        with torch.autocast(dev.type, dtype=getattr(torch, dtype) if dtype else None, enabled=dtype is not None):
            loss_dict = model(imgs, tgts)
            loss = sum(loss_dict.values())
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()
        sched.step()
        value = float(loss.detach())  # synchronises with the device
        t2 = time.perf_counter()
        if not math.isfinite(value):
            raise RuntimeError(f"step {step}: loss is {value} ({ {k: float(v) for k, v in loss_dict.items()} })")
        losses.append(value)
        if step >= warmup:
            wait_ms.append((t1 - t0) * 1e3)
            step_ms.append((t2 - t1) * 1e3)
        if time.perf_counter() - t_loop > time_limit_s and step + 1 > warmup + 5:
            stopped_early = True
            break
    wall = time.perf_counter() - wall_start
    timed = len(step_ms)
    fifth = max(1, len(losses) // 5)
    first, last = float(sum(losses[:fifth]) / fifth), float(sum(losses[-fifth:]) / fifth)
    result = {
        "gpu": cuda,
        "device_name": torch.cuda.get_device_name(dev) if cuda else "cpu",
        "steps_run": len(losses),
        "steps_timed": timed,
        "stopped_early": stopped_early,
        "step_ms_median": median(step_ms),
        "images_per_s": batch_size * timed / wall if timed else float("nan"),
        "data_wait_fraction": (sum(wait_ms) / 1e3) / wall if timed else float("nan"),
        "data_wait_ms_median": median(wait_ms),
        "peak_gpu_memory_gib": torch.cuda.max_memory_allocated(dev) / 2**30 if cuda else None,
        "loss_first_fifth": first,
        "loss_last_fifth": last,
        "loss_went_down": last < first,
        "losses": losses,
        "world_s": t_world,
        "total_s": time.perf_counter() - t_start,
        "config": {
            "size": [width, height],
            "batch_size": batch_size,
            "workers": workers,
            "augment": augment,
            "backbone": backbone,
            "weights": weights or None,
            "precision": precision,
            "root": str(tree),
            "cpu_count": os.cpu_count(),
        },
    }
    del loader, batches
    return result


def report(result: dict) -> None:
    if not result.get("gpu") and "reason" in result:
        print(result["reason"])
        return
    c = result["config"]
    print(
        f"{result['device_name']}: {c['backbone']} x2 frozen, {c['size'][0]}x{c['size'][1]}, {c['precision']}, "
        f"batch {c['batch_size']}, {c['workers']} workers, augment={c['augment']}, {result['steps_run']} steps "
        f"({result['steps_timed']} timed{', stopped at the time limit' if result['stopped_early'] else ''})"
    )
    mem = result["peak_gpu_memory_gib"]
    print_table(
        ["step ms (median)", "images/s", "waiting for data", "peak GPU memory GiB", "loss first -> last fifth"],
        [
            [
                result["step_ms_median"],
                result["images_per_s"],
                f"{100 * result['data_wait_fraction']:.1f}%",
                "-" if mem is None else mem,
                f"{result['loss_first_fifth']:.3f} -> {result['loss_last_fifth']:.3f}",
            ]
        ],
    )
    print(
        f"loss went down: {result['loss_went_down']}; total {result['total_s']:.0f} s (world {result['world_s']:.0f} s)"
    )


def main(argv: list[str]) -> dict:
    args = parse_kv(argv, DEFAULTS)
    out = args.pop("out") or None
    args["root"] = args["root"] or None
    args["weights"] = args["weights"] or None
    result = run(**args)
    report(result)
    if result.get("gpu") or "reason" not in result:
        write_json(result, "gpu", out)
    return result
