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

Usage::

    vusnet-bench train [backbone=resnet50] [width=512] [batch=2] [steps=5] [warmup=1] [augment=true]
                       [augment_files=4] [device=cpu] [out=FILE]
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


def _step_fn(model: nn.Module, images, targets):
    opt = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=1e-4, momentum=0.9)
    model.train()

    def step() -> float:
        if images[0].is_cuda:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        losses = model(images, targets)
        sum(losses.values()).backward()
        opt.step()
        if images[0].is_cuda:
            torch.cuda.synchronize()
        return (time.perf_counter() - t0) * 1e3

    return step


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
            "out": "",
        },
    )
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
    step_vus, step_plain = _step_fn(vus, images, targets), _step_fn(plain, images, targets)
    t_vus, t_plain = [], []
    for i in range(args["warmup"] + args["steps"]):
        order = [(step_vus, t_vus), (step_plain, t_plain)]
        if i % 2:
            order.reverse()
        pair = [(lst, fn()) for fn, lst in order]
        if i >= args["warmup"]:
            for lst, t in pair:
                lst.append(t)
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
