"""Export of the VUS inference network to TorchScript or ONNX, checked against PyTorch.

The exported graph is :class:`InferenceNetwork`: one image (3, H, W) float in [0, 1] in, a tuple of
tensors out, in :data:`OUTPUTS` order (those the network predicts: ``part_masks`` without a part head,
``states`` without a state head, ``keypoints`` only with a person head)::

    boxes (n, 4) xyxy pixels, labels (n,) int64, scores (n,), masks (n, 1, H, W) and part_masks
    (n, 1, H, W) probabilities, states (n, 12) probabilities[, keypoints (n, K, 3), keypoints_scores (n, K)]

Both formats are recorded by tracing the eager network on an example image (``torch.jit.script`` of the
whole detector is not supported: torchvision's detection code and the VUS heads use Python the compiler
does not take). ONNX uses the TorchScript-based exporter (dynamic detection count). Limits: one image
per call; the thresholds (``box_score_thresh``, NMS, detections per image) are fixed at export; and the
graph is valid for the example's image size only (a traced graph keeps sizes the resize and paste steps
computed from it: on another size both formats give wrong boxes), so the ONNX input has a fixed
(3, H, W) shape and :func:`run_exported` refuses another size for TorchScript too (the size is stored in
the file as ``vusnet.json``). Export with the size you will run (resize images to it first).
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Iterator
from pathlib import Path

import torch
from torch import Tensor, nn

from augment.io import write_bytes

#: Output names, in the order the exported graph returns those present.
OUTPUTS = ("boxes", "labels", "scores", "masks", "part_masks", "states", "keypoints", "keypoints_scores")
FORMATS = ("onnx", "torchscript")


class InferenceNetwork(nn.Module):
    """A detector taking ``list[Tensor]`` and returning ``list[dict]`` as one image in, a tuple out.

    Args:
        model: ``VUSMaskRCNN`` (or any torchvision-style detector) in eval mode.
        outputs: the keys of its prediction dict to return, in this order (see :func:`output_names`).
    """

    def __init__(self, model: nn.Module, outputs: tuple[str, ...]):
        super().__init__()
        self.model = model
        self.outputs = tuple(outputs)

    def forward(self, image: Tensor) -> tuple[Tensor, ...]:
        pred = self.model([image])[0]
        return tuple(pred[k] for k in self.outputs)


def output_names(model: nn.Module, image: Tensor) -> tuple[str, ...]:
    """The :data:`OUTPUTS` the network predicts, found by running it once on ``image``."""
    with torch.no_grad():
        pred = model([image])[0]
    names = tuple(k for k in OUTPUTS if k in pred)
    if "boxes" not in names:
        raise ValueError(f"the network's prediction has no 'boxes' (keys: {sorted(pred)})")
    return names


def _check_image(image: Tensor) -> None:
    if image.ndim != 3 or image.shape[0] != 3 or not image.is_floating_point():
        raise ValueError(f"example image: expected (3, H, W) float in [0, 1], got {tuple(image.shape)} {image.dtype}")


def export(model: nn.Module, image: Tensor, out: str | Path, fmt: str, opset: int = 17) -> tuple[Path, tuple[str, ...]]:
    """Write ``model`` (eval mode, CPU) as ``fmt`` (``onnx`` | ``torchscript``) to ``out``, traced on ``image``.

    Returns the written path and the output names, in the order of the exported graph's outputs.
    """
    if fmt not in FORMATS:
        raise ValueError(f"format: expected one of {FORMATS}, got {fmt!r}")
    _check_image(image)
    model = model.eval()
    names = output_names(model, image)
    net = InferenceNetwork(model, names).eval()
    out = Path(out)
    with _without_crop_memory(model):
        data = _serialise(net, image, names, fmt, opset)
    write_bytes(out, data)
    return out, names


@contextlib.contextmanager
def _without_crop_memory(model: nn.Module) -> Iterator[None]:
    """The crop head's memory set aside while tracing: it is training state only, and its extra state (a
    dict of tensors in the state dict) is not something the ONNX tracer can read."""
    heads = getattr(model, "roi_heads", None)
    memory = getattr(heads, "crop_memory", None)
    if memory is None:
        yield
        return
    heads.crop_memory = None
    try:
        yield
    finally:
        heads.crop_memory = memory


def _serialise(net: nn.Module, image: Tensor, names: tuple[str, ...], fmt: str, opset: int) -> memoryview:
    """``net`` traced on ``image`` and serialised as ``fmt``, in memory: the caller writes it with the atomic
    helper, since torch's own writers abort the process on a full disk and leave a truncated file."""
    buffer = io.BytesIO()
    with torch.no_grad():
        if fmt == "torchscript":
            traced = torch.jit.trace(net, (image,), check_trace=False)
            meta = {"input_shape": list(image.shape), "outputs": list(names)}
            torch.jit.save(traced, buffer, _extra_files={"vusnet.json": json.dumps(meta)})
        else:
            dynamic = {n: {0: "detections"} for n in names}
            torch.onnx.export(
                net,
                (image,),
                buffer,
                dynamo=False,
                opset_version=opset,
                input_names=["image"],
                output_names=list(names),
                dynamic_axes=dynamic,
            )
    return buffer.getbuffer()


def _check_shape(path, expected, image: Tensor) -> None:
    if [int(v) for v in expected] != list(image.shape):
        raise ValueError(
            f"{path}: exported for images of shape {tuple(expected)}, got {tuple(image.shape)} "
            "(export again with image_size=[W,H] of your images, or resize them)"
        )


def run_exported(path: str | Path, fmt: str, image: Tensor) -> tuple[Tensor, ...]:
    """Run an exported file on one image; returns its outputs as CPU tensors."""
    if fmt == "torchscript":
        extra = {"vusnet.json": ""}
        net = torch.jit.load(str(path), _extra_files=extra)
        if extra["vusnet.json"]:
            _check_shape(path, json.loads(extra["vusnet.json"])["input_shape"], image)
        with torch.no_grad():
            return tuple(t.cpu() for t in net(image))
    if fmt != "onnx":
        raise ValueError(f"format: expected one of {FORMATS}, got {fmt!r}")
    try:
        import onnxruntime as ort
    except ImportError as e:
        raise ImportError(f"running {path} needs onnxruntime (pip install 'vusnet[export]')") from e
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    _check_shape(path, session.get_inputs()[0].shape, image)
    return tuple(torch.from_numpy(a) for a in session.run(None, {"image": image.numpy()}))


def compare(model: nn.Module, path: str | Path, fmt: str, image: Tensor, names: tuple[str, ...]) -> dict[str, float]:
    """Max absolute difference per output between the exported file and PyTorch on ``image``.

    Raises ``ValueError`` when the two detect a different number of instances or labels differ.
    """
    _check_image(image)
    with torch.no_grad():
        ref = InferenceNetwork(model.eval(), names)(image)
    got = run_exported(path, fmt, image)
    if len(got) != len(ref):
        raise ValueError(f"{path}: {len(got)} outputs, PyTorch gives {len(ref)} ({', '.join(names)})")
    diffs = {}
    for name, a, b in zip(names, got, ref, strict=True):
        if tuple(a.shape) != tuple(b.shape):
            raise ValueError(f"{path}: output {name!r} has shape {tuple(a.shape)}, PyTorch {tuple(b.shape)}")
        if name == "labels" and not torch.equal(a.long(), b.long()):
            raise ValueError(f"{path}: labels differ from PyTorch's")
        diffs[name] = float((a.double() - b.double()).abs().max()) if a.numel() else 0.0
    return diffs
