"""``vusnet-bench vhi_net``: the VHI head's cost at ``people x vehicles`` pairs vs the detector's forward.

One image at ``width`` (ApolloCar3D's aspect ratio), the VHI network (``vusnet.models.vhi.VHINet``) on the
VUS network with its person head (``backbone``, ``backbones``), random weights (timing only), inference:

- ``detector_ms``: the detector's forward (transform, backbone, RPN, box / mask / part / state /
  keypoint heads, post-processing), what ``VUSMaskRCNN`` costs alone;
- ``vhi_head_ms``: the VHI head on ``people`` x ``vehicles`` boxes: the per-box stream inputs (RoIAlign,
  the mask branch of the vehicles, the keypoints of the people) and the 225 pairs' patterns, streams and
  fusion (``VHINet.predict_pairs`` on the detector's features);
- ``ratio``: vhi_head_ms / detector_ms. Medians over ``repeat`` runs after ``warmup``.

Usage::

    vusnet-bench vhi_net [backbone=resnet50] [backbones=two_frozen] [width=846] [people=15] [vehicles=15]
                         [hidden=256] [keypoint_layers=8x512] [repeat=3] [warmup=1] [threads=0] [device=cpu]
"""

from __future__ import annotations

import platform
import warnings

import torch

from vusnet.bench.common import median, parse_kv, print_table, time_ms, write_json

DEFAULTS = {
    "backbone": "resnet50",
    "backbones": "two_frozen",
    "width": 846,
    "people": 15,
    "vehicles": 15,
    "hidden": 256,
    "keypoint_layers": "8x512",
    "repeat": 3,
    "warmup": 1,
    "threads": 0,
    "device": "cpu",
    "out": "",
}


def _layers(spec: str) -> tuple[int, ...]:
    """``8x512`` -> eight 512s; ``256,256`` -> as listed."""
    if "x" in spec:
        n, c = spec.split("x")
        return (int(c),) * int(n)
    return tuple(int(v) for v in spec.split(","))


def boxes_grid(n: int, width: int, height: int, box_w: float, box_h: float, generator: torch.Generator) -> torch.Tensor:
    """``n`` random boxes of about ``box_w x box_h`` pixels inside the image: (n, 4) xyxy."""
    x0 = torch.rand(n, generator=generator) * (width - box_w)
    y0 = torch.rand(n, generator=generator) * (height - box_h)
    return torch.stack([x0, y0, x0 + box_w, y0 + box_h], dim=1)


def main(argv: list[str]) -> dict:
    from vusnet.models.vhi import VHINet

    args = parse_kv(argv, DEFAULTS)
    if args["threads"] > 0:
        torch.set_num_threads(args["threads"])
    width = args["width"]
    height = int(round(width * 2710 / 3384))
    device = torch.device(args["device"])
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random initialisation: timing only
        net = VHINet(
            {
                "backbone": args["backbone"],
                "backbones": args["backbones"],
                "min_size": height,
                "max_size": width,
                "person_head": True,
                "keypoint_layers": _layers(args["keypoint_layers"]),
            },
            hidden=args["hidden"],
        ).to(device)
    net.eval()
    image = [torch.rand(3, height, width, device=device)]
    g = torch.Generator().manual_seed(0)
    n_p, n_v = args["people"], args["vehicles"]
    boxes = [
        {
            "person_boxes": boxes_grid(n_p, width, height, width * 0.04, height * 0.2, g).to(device),
            "person_scores": torch.ones(n_p, device=device),
            "person_index": torch.arange(n_p, device=device),
            "vehicle_boxes": boxes_grid(n_v, width, height, width * 0.15, height * 0.15, g).to(device),
            "vehicle_scores": torch.ones(n_v, device=device),
            "vehicle_index": torch.arange(n_v, device=device),
        }
    ]

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    with torch.no_grad():
        image_list, _ = net.detector.transform(image)
        features = net.detector.features(image_list.tensors)

        def detector():
            net.detector(image)
            sync()

        def head():
            pairs = net.predict_pairs(features, image_list.image_sizes, boxes)
            sync()
            assert len(pairs[0]["scores"]) == n_p * n_v

        det_ms = time_ms(detector, args["repeat"], args["warmup"])
        head_ms = time_ms(head, args["repeat"], args["warmup"])
    result = {
        "backbone": args["backbone"],
        "backbones": args["backbones"],
        "image": [width, height],
        "pairs": n_p * n_v,
        "detector_ms": median(det_ms),
        "vhi_head_ms": median(head_ms),
        "ratio": median(head_ms) / median(det_ms),
        "head_parameters_m": sum(p.numel() for n, p in net.named_parameters() if not n.startswith("detector.")) / 1e6,
        "device": str(device),
        "threads": torch.get_num_threads(),
        "machine": platform.processor() or platform.machine(),
    }
    print_table(
        ["what", "ms"],
        [["detector forward", result["detector_ms"]], [f"VHI head, {n_p}x{n_v} pairs", result["vhi_head_ms"]]],
    )
    print(f"ratio head / detector: {result['ratio']:.3f}")
    write_json(result, "vhi_net", args["out"] or None)
    return result
