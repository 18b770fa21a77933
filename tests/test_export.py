"""vusnet-export: the exported inference network gives PyTorch's outputs on the same image."""

from __future__ import annotations

import warnings
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from vusnet.cli.export import run_export
from vusnet.export import OUTPUTS, compare, export, run_exported
from vusnet.lit import VUSLitModule
from vusnet.paths import CONF_DIR

MODEL = {
    "backbone": "resnet18",  # a random MobileNetV3 gives every RoI the same ~0 features and scores
    "backbones": "single_trainable",
    "norm": "bn",
    "min_size": 128,
    "max_size": 160,
    "rpn_pre_nms_top_n_test": 50,
    "rpn_post_nms_top_n_test": 20,
    "box_score_thresh": 0.0,  # a random network: keep its detections so every output has rows
    "box_detections_per_img": 8,
}


@pytest.fixture(scope="module")
def checkpoint(module_tmp_path) -> Path:
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lit = VUSLitModule(model=MODEL, warmup_iters=0, train_image_every_n_steps=0, val_images=0)
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False)
    trainer.strategy.connect(lit)
    path = module_tmp_path / "model.ckpt"
    trainer.save_checkpoint(path)
    return path


def _cfg(**overrides):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="export", overrides=[f"{k}={v}" for k, v in overrides.items()])


def _reference(checkpoint: Path, image: torch.Tensor) -> dict:
    from vusnet.checkpoints import load_module

    model = load_module(VUSLitModule, checkpoint).model.eval()
    with torch.no_grad():
        return model([image])[0], model


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_exported_network_matches_pytorch(fmt, checkpoint, tmp_path, capsys):
    if fmt == "onnx":
        pytest.importorskip("onnxruntime", reason="the export extra (pip install '.[export]') is not installed")
    out = tmp_path / f"model.{fmt}"
    path = run_export(_cfg(ckpt_path=checkpoint, format=fmt, out=out))
    assert path == out and out.stat().st_size > 1_000_000
    printed = capsys.readouterr().out
    assert "outputs boxes, labels, scores, masks, part_masks, states" in printed and "8 detections" in printed

    # a second image, not the one the graph was traced on
    image = torch.rand(3, 128, 160, generator=torch.Generator().manual_seed(7))
    ref, model = _reference(checkpoint, image)
    got = run_exported(out, fmt, image)
    names = tuple(k for k in OUTPUTS if k in ref)
    assert names == ("boxes", "labels", "scores", "masks", "part_masks", "states")
    assert len(got) == len(names)
    for name, value in zip(names, got, strict=True):
        assert value.shape == ref[name].shape, name
        assert ref[name].shape[0] == 8, name
        if name == "labels":
            assert torch.equal(value.long(), ref[name])
        else:
            torch.testing.assert_close(value.float(), ref[name].float(), atol=1e-3, rtol=1e-3, msg=name)
    assert ref["masks"].shape[-2:] == (128, 160) and ref["states"].shape[1] == 12
    assert len(set(ref["scores"].tolist())) == 8  # distinct scores: the comparison is order-exact
    diffs = compare(model, out, fmt, image, names)
    assert set(diffs) == set(names) and max(diffs.values()) < 1e-3
    # the graph holds the example's size: another size is refused, not answered wrongly
    with pytest.raises(ValueError, match=r"exported for images of shape \(3, 128, 160\), got \(3, 200, 150\)"):
        run_exported(out, fmt, torch.rand(3, 200, 150))


def test_bad_format_and_image_are_refused(checkpoint, tmp_path):
    with pytest.raises(SystemExit, match="format: expected one of onnx, torchscript, got 'tflite'"):
        run_export(_cfg(ckpt_path=checkpoint, format="tflite"))
    with pytest.raises(ValueError, match=r"example image: expected \(3, H, W\)"):
        export(torch.nn.Identity(), torch.rand(1, 3, 8, 8), tmp_path / "x.pt", "torchscript")


def test_full_disk_keeps_the_previous_file_and_says_so(checkpoint, tmp_path):
    """torch's own writers abort the process on a full disk and leave a truncated file; the export is
    serialised in memory and written by the atomic helper instead."""
    from tests.faults import fill, small_disk

    with small_disk(tmp_path, "4m") as disk:
        out = disk / "model.torchscript"
        out.write_bytes(b"previous export")
        fill(disk, leave=0)
        with pytest.raises(SystemExit, match=rf"{out}: no space left on device: the write needs at least"):
            run_export(_cfg(ckpt_path=checkpoint, format="torchscript", out=out, check=False))
        assert out.read_bytes() == b"previous export"
        assert sorted(p.name for p in disk.iterdir()) == ["filler.bin", "model.torchscript"]


@pytest.mark.slow
def test_crop_head_network_exports_without_its_training_memory(tmp_path):
    """The crop head's memory is extra state (a dict in the state dict) that the ONNX tracer cannot read:
    the export sets it aside, and the network keeps it."""
    pytest.importorskip("onnxruntime", reason="the export extra (pip install '.[export]') is not installed")
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lit = VUSLitModule(
            model={**MODEL, "crop_head": True, "crop_memory": 16, "state_on": "uncommon"},
            warmup_iters=0,
            train_image_every_n_steps=0,
            val_images=0,
        )
    model = lit.model.eval()
    memory = model.roi_heads.crop_memory
    image = torch.rand(3, 128, 160, generator=torch.Generator().manual_seed(3))
    other = torch.rand(3, 128, 160, generator=torch.Generator().manual_seed(7))
    for fmt in ("torchscript", "onnx"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            path, names = export(model, image, tmp_path / f"model.{fmt}", fmt)
        assert names == ("boxes", "labels", "scores", "masks", "part_masks", "states")
        diffs = compare(model, path, fmt, other, names)
        assert max(diffs.values()) < 1e-3, (fmt, diffs)
        assert model.roi_heads.crop_memory is memory
