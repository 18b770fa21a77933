"""vusnet-predict never destroys its input, keeps every result apart, goes on past bad images and counts
only files it wrote; eval and predict load checkpoints through the one checked loader."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import pytest
import torch
from omegaconf import OmegaConf

from augment.io import ImageReadError, read_image
from tests.faults import fill, noise_image, small_disk, write_jpeg, write_png
from vusnet.checkpoints import CheckpointError
from vusnet.cli.predict import predict
from vusnet.lit import VUSLitModule
from vusnet.models.toy import toy_batch

MODEL = {
    "backbone": "mobilenet_v3",
    "backbones": "single_trainable",
    "norm": "bn",
    "min_size": 64,
    "max_size": 80,
    "rpn_pre_nms_top_n_test": 20,
    "rpn_post_nms_top_n_test": 10,
}
H, W = 48, 64


@pytest.fixture(scope="module")
def vus_ckpt(module_tmp_path) -> Path:
    """A real VUSLitModule checkpoint (1 step of a small network; its numbers do not matter)."""
    out = module_tmp_path
    torch.manual_seed(0)
    with pytest.warns(UserWarning, match="randomly initialised"):
        lit = VUSLitModule(model=MODEL, warmup_iters=0, train_image_every_n_steps=0, val_images=0)
    images, targets = toy_batch(1, H, W, seed=0)
    loader = torch.utils.data.DataLoader(
        [(images[0], targets[0])], batch_size=1, collate_fn=lambda b: tuple(zip(*b, strict=True))
    )
    trainer = L.Trainer(
        max_steps=1, logger=False, enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False
    )
    trainer.fit(lit, train_dataloaders=loader)
    path = out / "fit.ckpt"
    trainer.save_checkpoint(path)
    return path


def _cfg(ckpt: Path, inp: Path, out: Path):
    return OmegaConf.create(
        {"ckpt_path": str(ckpt), "input": str(inp), "output": str(out), "score_thresh": 0.0, "device": "cpu"}
        | {"image_size": None}
    )


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _images(folder: Path) -> None:
    write_jpeg(folder / "a" / "x.jpg", noise_image(H, W, 1))
    write_jpeg(folder / "b" / "x.jpg", noise_image(H, W, 2))
    write_png(folder / "a" / "x.png", noise_image(H, W, 3))


@pytest.mark.parametrize("where", ["same", "inside"])
def test_output_equal_to_or_inside_input_is_refused_and_input_untouched(vus_ckpt, tmp_path, where):
    inp = tmp_path / "in"
    _images(inp)
    before = _snapshot(inp)
    out = inp if where == "same" else inp / "a" / "results"
    with pytest.raises(SystemExit) as ei:
        predict(_cfg(vus_ckpt, inp, out))
    assert f"output={out}" in str(ei.value) and "input folder" in str(ei.value)
    assert _snapshot(inp) == before


def test_same_names_in_subfolders_and_extensions_do_not_collide(vus_ckpt, tmp_path, capsys):
    inp, out = tmp_path / "in", tmp_path / "out"
    _images(inp)
    before = _snapshot(inp)
    overlays = predict(_cfg(vus_ckpt, inp, out))
    names = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert names == ["a/x.jpg.json", "a/x.jpg.png", "a/x.png.json", "a/x.png.png", "b/x.jpg.json", "b/x.jpg.png"]
    assert len(overlays) == 3
    docs = {n: json.loads((out / n).read_text()) for n in names if n.endswith(".json")}
    assert {d["image"] for d in docs.values()} == {str(inp / "a/x.jpg"), str(inp / "b/x.jpg"), str(inp / "a/x.png")}
    assert read_image(out / "a/x.png.png").shape == (H, W, 3)
    assert "wrote 3 overlays and 3 JSON files" in capsys.readouterr().out
    assert _snapshot(inp) == before


def test_bad_images_are_listed_the_rest_processed_exit_status_1(vus_ckpt, tmp_path, capsys):
    inp, out = tmp_path / "in", tmp_path / "out"
    _images(inp)
    cut = inp / "b" / "x.jpg"
    cut.write_bytes(cut.read_bytes()[:300])
    (inp / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(SystemExit) as ei:
        predict(_cfg(vus_ckpt, inp, out))
    assert ei.value.code == 1
    text = capsys.readouterr().out
    assert "wrote 2 overlays and 2 JSON files" in text and "2 unreadable images" in text
    assert f"{cut}: unreadable image (truncated JPEG" in text and f"{inp / 'broken.png'}: unreadable image" in text
    assert sorted(p.name for p in out.rglob("*.json")) == ["x.jpg.json", "x.png.json"]
    assert not (out / "b").exists()


def test_full_disk_counts_only_files_written_and_leaves_no_empty_json(vus_ckpt, tmp_path, capsys):
    inp = tmp_path / "in"
    _images(inp)
    with small_disk(tmp_path, "1m") as disk:
        out = disk / "out"
        fill(disk, leave=0)
        with pytest.raises(SystemExit) as ei:
            predict(_cfg(vus_ckpt, inp, out))
        msg = str(ei.value)
        assert msg.startswith("stopped: ") and "x.jpg.png: no space left on device" in msg and "bytes are free" in msg
        assert "wrote 0 overlays and 0 JSON files" in capsys.readouterr().out
        assert [p for p in disk.rglob("*") if p.is_file() and p.name != "filler.bin"] == []


def test_eval_and_predict_name_a_corrupt_checkpoint(vus_ckpt, tmp_path):
    inp = tmp_path / "in"
    _images(inp)
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(vus_ckpt.read_bytes()[:5000])
    with pytest.raises(CheckpointError) as ei:
        predict(_cfg(bad, inp, tmp_path / "out"))
    assert str(ei.value).startswith(f"{bad}: not a readable vusnet checkpoint (truncated")
    assert "weights_only" not in str(ei.value)
    assert not (tmp_path / "out").exists()
    from vusnet.cli.eval import evaluate

    cfg = OmegaConf.create({"ckpt_path": str(bad), "seed": 0, "split": "test"})
    with pytest.raises(CheckpointError, match=r"bad\.ckpt: not a readable vusnet checkpoint"):
        evaluate(cfg)


def test_strict_reader_is_what_predict_uses(tmp_path):
    p = tmp_path / "x.jpg"
    data = write_jpeg(p, noise_image(H, W))
    p.write_bytes(data[:-50])
    with pytest.raises(ImageReadError):
        read_image(p)
