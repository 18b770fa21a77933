"""``vusnet-bench train``: train-step time of the two-backbone VUS network vs a plain Mask R-CNN.

Compared on the same batch in the same process, step by step: the VUS network with two frozen backbones
(concat fusion, 512-channel heads, part channel and state head) against torchvision's Mask R-CNN with one
trainable backbone (``maskrcnn_resnet50_fpn(weights=None, weights_backbone=None)``, i.e. all five
stages trainable, ordinary BatchNorm: what torchvision builds without weights). A step is zero_grad +
forward + backward + SGD step. The two models alternate (A B, then B A, ...) so drift in machine load hits
both; ``step_ratio`` is the median over pairs of t_VUS / t_plain (target <= 1.1).

The data side: ``augment_ms_per_image`` is the median time of one VUS edit of a whole image
(``augment.edit.edit_scene``: every car that passes the sampler edited) on scenes of the real ApolloCar3D
car models (automatic part annotations) and car_poses under ``../shared`` at the benchmark's image size,
one core. It is ``null`` (with ``augment_note`` saying why) when the editing code or that material is not available.

``mixed_precision=bf16|auto`` measures something else: the network of a model config (``model=vus_cpu``,
the CPU default, unless given) built twice with the same weights, one computing in float32 and one with
``VUSMaskRCNN(mixed_precision=...)``, on the same batch at ``width`` (424 px for the CPU default), steps
alternating as above and AdamW as that config trains; ``speedup`` is the median over pairs of
t_float32 / t_mixed. Each network trains on its own copy of the weights, so their losses drift apart
step by step; the last step's losses are printed side by side.

Usage::

    vusnet-bench train [backbone=resnet50] [width=512] [batch=2] [steps=5] [warmup=1] [augment=true]
                       [augment_files=4] [device=cpu] [out=FILE]
    vusnet-bench train mixed_precision=bf16 [model=vus_cpu] [width=424] [steps=8] [warmup=2]
"""

from __future__ import annotations

import platform
import time
import warnings

import torch
from torch import nn

from vusnet.bench.common import median, parse_kv, print_table, write_json


def plain_maskrcnn(backbone: str, min_size: int, max_size: int) -> nn.Module:
    """torchvision's Mask R-CNN without weights: one backbone, all stages trainable, BatchNorm2d."""
    from torchvision.models.detection import MaskRCNN, maskrcnn_resnet50_fpn
    from torchvision.models.detection.backbone_utils import resnet_fpn_backbone

    if backbone == "resnet50":
        return maskrcnn_resnet50_fpn(
            weights=None, weights_backbone=None, num_classes=3, min_size=min_size, max_size=max_size
        )
    fpn = resnet_fpn_backbone(backbone_name=backbone, weights=None, norm_layer=nn.BatchNorm2d, trainable_layers=5)
    return MaskRCNN(fpn, num_classes=3, min_size=min_size, max_size=max_size)


def _step_fn(model: nn.Module, images, targets, optimizer: str = "sgd", last: dict | None = None):
    params = [p for p in model.parameters() if p.requires_grad]
    if optimizer == "adamw":
        opt: torch.optim.Optimizer = torch.optim.AdamW(params, lr=1e-4)
    else:
        opt = torch.optim.SGD(params, lr=1e-4, momentum=0.9)
    model.train()

    def step() -> float:
        if images[0].is_cuda:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        losses = model(images, [dict(t) for t in targets])
        sum(losses.values()).backward()
        opt.step()
        if images[0].is_cuda:
            torch.cuda.synchronize()
        if last is not None:
            last.update({k: float(v) for k, v in losses.items()})
        return (time.perf_counter() - t0) * 1e3

    return step


def _paired(fns: list, steps: int, warmup: int) -> list[list[float]]:
    """Step times of each function, the order reversed every other round so that load drift hits all."""
    times: list[list[float]] = [[] for _ in fns]
    for i in range(warmup + steps):
        order = list(range(len(fns)))
        if i % 2:
            order.reverse()
        timed = [(j, fns[j]()) for j in order]
        if i >= warmup:
            for j, t in timed:
                times[j].append(t)
    return times


def config_network(model: str, **overrides) -> nn.Module:
    """The ``VUSMaskRCNN`` of ``conf/model/<model>.yaml`` (as ``vusnet-train model=<model>`` builds it)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate

    import vusnet.cli.train  # noqa: F401  (the configs' resolvers)
    from vusnet.paths import CONF_DIR

    choices = [f"model={model}", "paths.output_dir=unused"]
    if GlobalHydra.instance().is_initialized():  # inside vusnet-bench's Hydra app: its search path is conf/
        cfg = compose("train", overrides=choices)
    else:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose("train", overrides=choices)
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random initialisation is the point here
        return instantiate(cfg.model.model, **overrides)


def precision_main(args: dict) -> dict:
    """float32 against ``mixed_precision`` on one config's network (see the module docstring)."""
    from vusnet.models.toy import toy_batch

    width = args["width"]
    height = int(round(width * 2710 / 3384))
    device = torch.device(args["device"])
    model_name = args["model"] or "vus_cpu"
    size = {"min_size": height, "max_size": width}
    plain = config_network(model_name, mixed_precision="off", **size).to(device)
    mixed = config_network(model_name, mixed_precision=args["mixed_precision"], **size).to(device)
    mixed.load_state_dict(plain.state_dict())
    images, targets = toy_batch(args["batch"], height, width, seed=0)
    images = [im.to(device) for im in images]
    targets = [{k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in t.items()} for t in targets]
    last: dict[str, dict] = {"float32": {}, "mixed": {}}
    fns = [_step_fn(m, images, targets, "adamw", last[k]) for m, k in ((plain, "float32"), (mixed, "mixed"))]
    t_plain, t_mixed = _paired(fns, args["steps"], args["warmup"])
    result = {
        "speedup": median([a / b for a, b in zip(t_plain, t_mixed, strict=True)]),
        "step_ms": {"float32": t_plain, "mixed": t_mixed},
        "last_losses": last,
        "config": {
            **{k: v for k, v in args.items() if k != "out"},
            "model": model_name,
            "height": height,
            "torch_threads": torch.get_num_threads(),
            "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor(),
        },
    }
    print(
        f"train step of model={model_name}, {args['batch']} images {width}x{height}, device {device}, "
        f"{args['steps']} paired steps after {args['warmup']} warm-up, float32 against "
        f"mixed_precision={args['mixed_precision']}"
    )
    print_table(["compute", "median ms/step"], [["float32", median(t_plain)], ["mixed", median(t_mixed)]])
    print(f"speedup (median of paired t_float32 / t_mixed): {result['speedup']:.3f}")
    print("last step's losses, float32 / mixed:")
    for k in last["float32"]:
        print(f"  {k:18s} {last['float32'][k]:.4f} / {last['mixed'].get(k, float('nan')):.4f}")
    write_json(result, "train_precision", args["out"] or None)
    return result


def augment_ms_per_image(size: tuple[int, int], files: int) -> tuple[float | None, str]:
    """Median ms of ``edit_scene`` per image at ``size`` (W, H), or (None, reason)."""
    try:
        import numpy as np

        from augment.edit import EditConfig, edit_scene
        from datamodules.shaded_scenes import build_scene, load_real
        from vusnet.paths import SHARED_DIR
    except ImportError as e:
        return None, f"VUS editing not importable: {e}"
    root = SHARED_DIR / "apollocar3d"
    if not (root / "car_models_json").is_dir() or not (root / "car_poses").is_dir():
        return None, f"no real car models/poses under {root}"
    import cv2
    import numba

    numba.set_num_threads(1)
    cv2.setNumThreads(1)
    models, poses = load_real(root / "car_models_json", "auto", root / "car_poses")
    times = []
    for i, cars in enumerate(poses[:files]):
        scene = build_scene(models, cars, size)
        for r in range(2):  # the first pass warms numba and the model caches
            rng = np.random.default_rng(1000 * i + r)
            t0 = time.perf_counter()
            edit_scene(scene, rng, EditConfig())
            if r:
                times.append((time.perf_counter() - t0) * 1e3)
    return median(times), f"edit_scene over {len(times)} scenes of real car_poses, one core"


def main(argv: list[str]) -> dict:
    args = parse_kv(
        argv,
        {
            "backbone": "resnet50",
            "width": 512,
            "batch": 2,
            "steps": 5,
            "warmup": 1,
            "augment": True,
            "augment_files": 4,
            "device": "cpu",
            "mixed_precision": "",
            "model": "",
            "out": "",
        },
    )
    if args["mixed_precision"]:
        return precision_main(args)
    if args["model"]:
        raise SystemExit("model= goes with mixed_precision= (the paired comparison builds its own networks)")
    from vusnet.models import VUSMaskRCNN
    from vusnet.models.toy import toy_batch

    width = args["width"]
    height = int(round(width * 2710 / 3384))  # ApolloCar3D aspect ratio
    device = torch.device(args["device"])
    images, targets = toy_batch(args["batch"], height, width, seed=0)
    # The person (label 3) is dropped for both networks: the plain one would learn it otherwise.
    targets = [
        {
            k: (v[t["labels"] < 3] if k in ("boxes", "labels", "masks", "part_masks", "states") else v)
            for k, v in t.items()
        }
        for t in targets
    ]
    images = [im.to(device) for im in images]
    targets = [{k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in t.items()} for t in targets]

    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random initialisation is the point here
        vus = VUSMaskRCNN(
            backbone=args["backbone"], backbones="two_frozen", fusion="concat", min_size=height, max_size=width
        ).to(device)
    plain = plain_maskrcnn(args["backbone"], height, width).to(device)
    t_vus, t_plain = _paired(
        [_step_fn(vus, images, targets), _step_fn(plain, images, targets)], args["steps"], args["warmup"]
    )
    ratios = [a / b for a, b in zip(t_vus, t_plain, strict=True)]
    aug, note = (
        (None, "augment=false") if not args["augment"] else augment_ms_per_image((width, height), args["augment_files"])
    )
    result = {
        "step_ratio": median(ratios),
        "train_ms_per_image": median(t_vus) / args["batch"],
        "plain_train_ms_per_image": median(t_plain) / args["batch"],
        "augment_ms_per_image": aug,
        "augment_note": note,
        "step_ms": {"vus_two_frozen": t_vus, "plain_single_trainable": t_plain},
        "trainable_params": {
            "vus_two_frozen": sum(p.numel() for p in vus.parameters() if p.requires_grad),
            "plain_single_trainable": sum(p.numel() for p in plain.parameters() if p.requires_grad),
        },
        "config": {
            **{k: v for k, v in args.items() if k != "out"},
            "height": height,
            "torch_threads": torch.get_num_threads(),
            "machine": platform.processor() or platform.machine(),
            "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        },
    }
    print(
        f"train step, {args['batch']} images {width}x{height}, backbone {args['backbone']}, device {device}, "
        f"{args['steps']} paired steps after {args['warmup']} warm-up"
    )
    print_table(
        ["network", "median ms/step", "ms/image", "trainable params"],
        [
            [
                "VUS two frozen backbones (concat, all heads)",
                median(t_vus),
                result["train_ms_per_image"],
                result["trainable_params"]["vus_two_frozen"],
            ],
            [
                "plain Mask R-CNN, one trainable backbone",
                median(t_plain),
                result["plain_train_ms_per_image"],
                result["trainable_params"]["plain_single_trainable"],
            ],
        ],
    )
    print(f"step_ratio (median of paired t_VUS / t_plain): {result['step_ratio']:.3f}")
    aug_txt = "null" if aug is None else f"{aug:.1f}"
    print(f"augment_ms_per_image: {aug_txt} ({note})")
    write_json(result, "train", args["out"] or None)
    return result
