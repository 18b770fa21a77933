"""``vusnet-predict input=VIDEO|DIR_OF_FRAMES``: an annotated video and one JSON per frame."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from tests.test_entry_points import _run, checkpoint  # noqa: F401  (the checkpoint fixture)
from vusnet.cli.predict import VideoSink, annotate_video, video_frames


def _write_video(path, frames: int, size=(160, 128), fps: float = 12.0):
    sink = VideoSink(path, fps)
    rng = np.random.default_rng(0)
    for _ in range(frames):
        sink.write(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    return sink.close()


def _stub(tensor):
    """One confident uncommon car in the top-left quarter, its bonnet lifted."""
    _, h, w = tensor.shape
    mask = torch.zeros(1, 1, h, w)
    mask[..., : h // 2, : w // 2] = 1.0
    states = torch.zeros(1, 12)
    states[0, 0] = 0.9
    return {
        "boxes": torch.tensor([[0.0, 0.0, w / 2, h / 2]]),
        "labels": torch.tensor([2]),
        "scores": torch.tensor([0.95]),
        "masks": mask,
        "part_masks": mask * 0,
        "states": states,
    }


def test_annotate_video_writes_every_frame_and_its_json(tmp_path):
    src = _write_video(tmp_path / "in.mp4", 5)
    frames, fps = video_frames(src)
    assert fps == pytest.approx(12.0)
    video, n = annotate_video(frames, _stub, tmp_path / "out" / "in.mp4", tmp_path / "out" / "in", fps, 0.5)
    assert n == 5 and video == tmp_path / "out" / "in.mp4"
    back, _ = video_frames(video)
    back = list(back)
    assert len(back) == 5 and back[0].shape == (128, 160, 3)
    assert not list((tmp_path / "out").glob(".*tmp-*"))  # the temporary file was renamed into place
    for i in range(5):
        doc = json.loads((tmp_path / "out" / "in" / f"frame_{i:06d}.json").read_text())
        assert doc["frame"] == i and doc["time_s"] == pytest.approx(i / 12.0)
        (inst,) = doc["instances"]
        assert inst["category"] == "car_uncommon" and inst["box_xyxy"] == [0.0, 0.0, 80.0, 64.0]
        assert inst["states"]["bonnet_lifted"] == 0.9


def test_a_failing_frame_leaves_no_video_behind(tmp_path):
    def frames():
        yield np.zeros((32, 48, 3), np.uint8)
        raise RuntimeError("decoder died")

    with pytest.raises(RuntimeError, match="decoder died"):
        annotate_video(frames(), _stub, tmp_path / "v.mp4", tmp_path / "v", 10.0, 0.5)
    assert not (tmp_path / "v.mp4").exists() and not list(tmp_path.glob(".*tmp-*"))


def test_an_unreadable_video_names_the_file(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(SystemExit, match="bad.mp4"):
        frames, _ = video_frames(bad)
        next(frames)


@pytest.mark.slow
def test_predict_on_a_video_and_on_a_folder_of_frames(checkpoint, tmp_path):  # noqa: F811
    src = _write_video(tmp_path / "clip.mp4", 3)
    out = tmp_path / "pred"
    proc = _run(
        "vusnet.cli.predict",
        [f"ckpt_path={checkpoint}", f"input={src}", f"output={out}", "score_thresh=0.0", f"hydra.run.dir={tmp_path}/r"],
        tmp_path,
    )
    frames, fps = video_frames(out / "clip.mp4")
    assert len(list(frames)) == 3 and fps == pytest.approx(12.0)
    assert sorted(p.name for p in (out / "clip").iterdir()) == [f"frame_{i:06d}.json" for i in range(3)]
    assert "3 frames at 12 fps" in proc.stdout
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(2):
        cv2.imwrite(str(folder / f"{i:03d}.jpg"), np.full((128, 160, 3), 60 * i, np.uint8))
    _run(
        "vusnet.cli.predict",
        [
            f"ckpt_path={checkpoint}",
            f"input={folder}",
            f"output={out}",
            "video=true",
            "fps=5",
            f"hydra.run.dir={tmp_path}/r2",
        ],
        tmp_path,
    )
    frames, fps = video_frames(out / "frames.mp4")
    assert len(list(frames)) == 2 and fps == pytest.approx(5.0)
    assert json.loads((out / "frames" / "frame_000001.json").read_text())["frame"] == 1
