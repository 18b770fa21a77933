"""``vusnet-export ckpt_path=CKPT format=onnx|torchscript out=FILE``: export the inference network (conf/export.yaml).

The checkpoint's network is traced on an example image (``image=FILE`` or a random one of ``image_size``)
and written as ONNX or TorchScript (:mod:`vusnet.export`); with ``check=true`` (default) the exported file
runs on the same image and its outputs are compared with PyTorch's (max abs difference per output <= atol).
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from vusnet.paths import CONF_DIR

SUFFIX = {"onnx": ".onnx", "torchscript": ".pt"}


def example_image(image: str | None, size, model: torch.nn.Module, seed: int) -> torch.Tensor:
    """(3, H, W) float in [0, 1]: ``image`` read (resized to ``size`` (W, H) when given), else random of ``size``
    (default: the network's ``max_size`` x ``min_size``)."""
    import cv2
    import numpy as np

    if image:
        from datamodules.apollocar3d import read_image

        rgb = read_image(Path(image))
        if size is not None and (rgb.shape[1], rgb.shape[0]) != tuple(int(v) for v in size):
            rgb = cv2.resize(rgb, tuple(int(v) for v in size), interpolation=cv2.INTER_AREA)
        return torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float().div_(255.0)
    if size is None:
        transform = model.transform
        size = (int(transform.max_size), int(min(transform.min_size)))
    width, height = (int(v) for v in size)
    return torch.rand(3, height, width, generator=torch.Generator().manual_seed(seed))


def run_export(cfg: DictConfig) -> Path:
    from augment.io import DiskFullError
    from vusnet.checkpoints import load_module
    from vusnet.export import FORMATS, compare, export
    from vusnet.lit import VUSLitModule

    fmt = str(cfg.format)
    if fmt not in FORMATS:
        raise SystemExit(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt == "onnx":
        try:
            import onnx  # noqa: F401  (torch.onnx.export needs it)
        except ImportError:
            raise SystemExit("format=onnx needs the onnx package: pip install 'vusnet[export]'") from None
    model = load_module(VUSLitModule, Path(cfg.ckpt_path), map_location="cpu").model.eval()
    if hasattr(model, "set_mixed_precision"):
        model.set_mixed_precision("off")  # the exported graphs compute in float32, whatever the fit used
    image = example_image(cfg.image, cfg.image_size, model, int(cfg.seed))
    out = Path(cfg.out) if cfg.out else Path(cfg.paths.output_root) / "export" / f"model{SUFFIX[fmt]}"
    try:
        path, names = export(model, image, out, fmt, opset=int(cfg.opset))
    except DiskFullError as e:  # the file keeps its previous content, if any
        raise SystemExit(str(e)) from e
    print(f"wrote {path} ({fmt}; input image (3, H, W) float in [0, 1]; outputs {', '.join(names)})")
    if cfg.check:
        diffs = compare(model, path, fmt, image, names)
        with torch.no_grad():
            n = int(model([image])[0]["boxes"].shape[0])
        print(f"check on a {image.shape[2]}x{image.shape[1]} image, {n} detections: max abs difference to PyTorch")
        for name, d in diffs.items():
            print(f"  {name:18s} {d:.3g}")
        worst = max(diffs, key=lambda k: diffs[k])
        if diffs[worst] > float(cfg.atol):
            raise SystemExit(f"{path}: output {worst!r} differs from PyTorch by {diffs[worst]:.3g} > atol {cfg.atol}")
        if n == 0:
            print("  (no detections on this image: pass image=FILE with cars for a meaningful check)")
    return path


@hydra.main(config_path=str(CONF_DIR), config_name="export", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_export(cfg)


if __name__ == "__main__":
    main()
