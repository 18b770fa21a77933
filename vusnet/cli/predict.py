"""``vusnet-predict ckpt_path=... input=FILE|DIR|VIDEO output=DIR``: run a checkpoint on images or a video.

Writes ``<name>.<ext>.png`` overlays (common cars green, uncommon red with the dynamic-part mask in blue
and the state text, as in the paper's Fig. 1) and ``<name>.<ext>.json`` with boxes, labels, scores, states
(the 12 items by name with probabilities) and RLE masks and part masks. The input's sub-folders are
mirrored under ``output`` and the input's extension is kept in the name, so ``a/x.jpg``, ``b/x.jpg`` and
``a/x.png`` get results of their own.

The input is never written to: an ``output`` equal to the input folder or inside it is refused. Files
are written atomically (:mod:`augment.io`); only files actually written are counted. An image that cannot
be read (missing, truncated, corrupt) is listed and the rest are processed; the exit status is then 1.
A full disk stops the run with a message naming the file, the bytes needed and free.

``input=VIDEO.mp4`` (or a folder of frames with ``video=true``) writes ``<output>/<name>.mp4``, the
overlays as a video (the input's frame rate; ``fps`` for a folder), and ``<output>/<name>/frame_NNNNNN.json``
per frame (the same fields, with the frame index and time).

Any vusnet checkpoint is read as the LightningModule class that wrote it (:func:`vusnet.lit.lit_class_of`).
A VHI checkpoint (``model=vhi``) draws people with their skeleton and a link per detected (person, vehicle)
pair whose top score is >= ``pair_thresh``, captioned with its interaction and part
(:func:`vusnet.visualize.draw_vhi_prediction`), and its JSON gets ``vhi``: the pairs >= ``pair_thresh``,
best first, as in ``vusnet-eval``'s ``vhi_predictions.json`` (:func:`vusnet.models.vhi.describe_pairs`):
``{person_box, vehicle_box, interaction, part, score, person, vehicle, text}``, boxes ``[x0, y0, x1, y1]``
pixels of the (resized) input, ``person``/``vehicle`` the indices of the paired boxes among the network's
detections (the numbers in ``text``, e.g. "person 2 get_out door_fl of vehicle 5"). Its person instances
carry ``keypoints`` (COCO's result layout: ``x, y, v`` for each of the 17 keypoints, flat) and
``keypoint_scores``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import cv2
import hydra
import numpy as np
from omegaconf import DictConfig

from augment.vocab import CATEGORIES, CATEGORY_PERSON, STATE_ITEMS
from vusnet.paths import CONF_DIR

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def list_images(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if files:
            return files
        raise SystemExit(f"input={path}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
    raise SystemExit(f"input={path}: no such file or folder")


def output_paths(images: list[Path], input_path: Path, out_dir: Path) -> list[tuple[Path, Path]]:
    """``(overlay, json)`` per image: the image's path relative to the input folder, with ``.png`` /
    ``.json`` appended to its full name (``a/x.jpg`` -> ``a/x.jpg.png``, ``a/x.jpg.json``). Raises
    ``SystemExit`` when ``out_dir`` is the input folder or inside it, or when an output would be an input."""
    root = input_path.resolve() if input_path.is_dir() else input_path.resolve().parent
    out = out_dir.resolve()
    if input_path.is_dir() and (out == root or root in out.parents):
        raise SystemExit(
            f"output={out_dir}: is {'the input folder' if out == root else 'inside the input folder'} "
            f"input={input_path}; choose a folder outside it (the input is never written to)"
        )
    pairs = []
    for img in images:
        rel = img.resolve().relative_to(root)
        pairs.append((out / rel.parent / f"{rel.name}.png", out / rel.parent / f"{rel.name}.json"))
    inputs = {p.resolve() for p in images}
    clash = [p for pair in pairs for p in pair if p in inputs]
    if clash:
        raise SystemExit(f"output={out_dir}: would overwrite the input image {clash[0]}; choose another folder")
    return pairs


def load_predictor(cfg: DictConfig):
    """The checkpoint ``cfg.ckpt_path`` as the LightningModule class that wrote it, in eval mode on
    ``cfg.device``."""
    from vusnet.checkpoints import load_module
    from vusnet.lit import lit_class_of

    ckpt = Path(cfg.ckpt_path)
    return load_module(lit_class_of(ckpt), ckpt, map_location=cfg.device).eval().to(cfg.device)


def _cpu(x):
    """Tensors of a prediction (nested dicts: a VHI network's ``vhi`` pairs) on the CPU."""
    if isinstance(x, dict):
        return {k: _cpu(v) for k, v in x.items()}
    return x.detach().cpu() if hasattr(x, "detach") else x


def infer(model, tensor, device: str) -> dict:
    """The network's prediction for one (3, H, W) float image in [0, 1], on the CPU."""
    import torch

    with torch.no_grad():
        return _cpu(model([tensor.to(device)])[0])


def draw(tensor, pred: dict, score_thresh: float, pair_thresh: float):
    """The overlay of one prediction: a VHI network's (with ``vhi`` pairs) or the VUS network's."""
    from vusnet.visualize import draw_prediction, draw_vhi_prediction

    if "vhi" in pred:
        return draw_vhi_prediction(tensor, pred, score_thresh, pair_thresh)
    return draw_prediction(tensor, pred, score_thresh)


def vhi_json(pred: dict, pair_thresh: float) -> list[dict]:
    """The described pairs of one VHI prediction whose top score is >= ``pair_thresh``, best first."""
    from augment.vocab import INTERACTION_LABELS, MOVABLE_PARTS
    from vusnet.models.vhi import describe_pairs

    out = describe_pairs(pred["vhi"], pair_thresh, INTERACTION_LABELS, MOVABLE_PARTS)
    for d in out:  # the precision of the instances' boxes and scores
        d["person_box"] = [round(v, 2) for v in d["person_box"]]
        d["vehicle_box"] = [round(v, 2) for v in d["vehicle_box"]]
        d["score"] = round(d["score"], 4)
    return out


def prediction_doc(pred: dict, score_thresh: float, pair_thresh: float, **head) -> dict:
    """The JSON document of one image or frame: ``head`` fields, ``instances`` and, for a VHI
    prediction, ``vhi``."""
    doc = {**head, "instances": prediction_json(pred, score_thresh)}
    if "vhi" in pred:
        doc["vhi"] = vhi_json(pred, pair_thresh)
    return doc


def prediction_json(pred: dict, score_thresh: float) -> list[dict]:
    from datamodules.vus_coco import encode_mask

    names = {c["id"]: c["name"] for c in CATEGORIES}
    out = []
    for i in range(len(pred["boxes"])):
        score = float(pred["scores"][i])
        if score < score_thresh:
            continue
        d = {
            "box_xyxy": [round(float(v), 2) for v in pred["boxes"][i]],
            "label": int(pred["labels"][i]),
            "category": names.get(int(pred["labels"][i]), str(int(pred["labels"][i]))),
            "score": round(score, 4),
        }
        if "states" in pred:
            d["states"] = {name: round(float(p), 4) for name, p in zip(STATE_ITEMS, pred["states"][i], strict=True)}
        if "masks" in pred:
            d["mask"] = encode_mask(np.asarray(pred["masks"][i]).reshape(pred["masks"].shape[-2:]) > 0.5)
        if "part_masks" in pred:
            d["part_mask"] = encode_mask(np.asarray(pred["part_masks"][i]).reshape(pred["part_masks"].shape[-2:]) > 0.5)
        if "keypoints" in pred and d["label"] == CATEGORY_PERSON:
            # COCO's result layout: x, y, v for each of the 17 keypoints, and the keypoint head's scores.
            d["keypoints"] = [round(float(v), 2) for v in np.asarray(pred["keypoints"][i]).reshape(-1)]
            if "keypoints_scores" in pred:
                d["keypoint_scores"] = [round(float(v), 4) for v in np.asarray(pred["keypoints_scores"][i])]
        out.append(d)
    return out


VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm")


def is_video(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES


def video_frames(path: Path) -> tuple[Iterator[np.ndarray], float]:
    """The frames of a video file as (H, W, 3) uint8 RGB, and its frame rate (0 when the file has none)."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SystemExit(f"input={path}: not a readable video (OpenCV cannot open it)")
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)

    def frames():
        try:
            while True:
                ok, bgr = cap.read()
                if not ok:
                    return
                yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        finally:
            cap.release()

    return frames(), fps


class VideoSink:
    """Annotated frames into ``path`` (mp4v), written under a temporary name in the same folder and renamed
    into place by :meth:`close`, so a stopped run never leaves a half video under the real name."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = Path(path), float(fps)
        self.tmp = self.path.with_name(f".{self.path.stem}.tmp-{os.getpid()}{self.path.suffix}")
        self.writer = None
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            h, w = rgb.shape[:2]
            self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not self.writer.isOpened():
                raise SystemExit(f"output={self.path}: OpenCV cannot write an mp4v video here")
        self.writer.write(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> Path | None:
        if self.writer is None:
            return None
        self.writer.release()
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.tmp.unlink(missing_ok=True)


def annotate_video(
    frames, infer, video_path: Path, json_dir: Path, fps: float, score_thresh: float, image_size=None, pair_thresh=0.3
):
    """Run ``infer`` (a (3, H, W) float tensor in [0, 1] -> the network's prediction dict on the CPU) on
    every frame; write the overlays as one video at ``fps`` and ``json_dir/frame_NNNNNN.json`` per frame
    (with ``vhi`` pairs >= ``pair_thresh`` for a VHI network). Returns ``(video path, number of frames)``."""
    import torch

    from augment.io import write_json

    sink = VideoSink(video_path, fps)
    try:
        for index, image in enumerate(frames):
            if image_size:
                image = cv2.resize(image, tuple(int(v) for v in image_size), interpolation=cv2.INTER_AREA)
            tensor = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0)
            with torch.no_grad():
                pred = _cpu(infer(tensor))
            sink.write(draw(tensor, pred, score_thresh, pair_thresh))
            doc = prediction_doc(
                pred,
                score_thresh,
                pair_thresh,
                frame=index,
                time_s=index / fps if fps > 0 else None,
                width=image.shape[1],
                height=image.shape[0],
            )
            write_json(json_dir / f"frame_{index:06d}.json", doc)
    except BaseException:
        sink.abort()
        raise
    return sink.close(), sink.frames


def predict_video(cfg: DictConfig, input_path: Path, out_dir: Path) -> Path:
    """``input`` = a video file, or a folder of frames with ``video=true`` (frames in name order, unreadable
    ones skipped and listed): ``<output>/<name>.mp4`` with the overlays and ``<output>/<name>/
    frame_NNNNNN.json`` per frame. ``fps`` sets the frame rate of a folder's video (and of a file that
    has none)."""
    from datamodules.apollocar3d import ApolloDataError, read_image

    fps = float(cfg.get("fps", 10.0))
    if not fps > 0:
        raise SystemExit(f"fps={cfg.get('fps')}: expected frames per second > 0")
    bad: list[str] = []
    if input_path.is_dir():
        files = list_images(input_path)
        output_paths(files, input_path, out_dir)  # refuses an output inside the input folder

        def frames():
            for f in files:
                try:
                    yield read_image(f)
                except ApolloDataError as e:
                    bad.append(str(e))
                    print(f"skipping {e}")

        frame_iter = frames()
    else:
        frame_iter, own_fps = video_frames(input_path)
        fps = own_fps if own_fps > 0 else fps
    video_path = out_dir / f"{input_path.stem}.mp4"
    if video_path.resolve() == input_path.resolve():
        raise SystemExit(f"output={out_dir}: would overwrite the input video {input_path}; choose another folder")
    model = load_predictor(cfg)
    written, n = annotate_video(
        frame_iter,
        lambda t: infer(model, t, cfg.device),
        video_path,
        out_dir / input_path.stem,
        fps,
        cfg.score_thresh,
        cfg.image_size,
        _pair_thresh(cfg),
    )
    print(f"wrote {written} ({n} frames at {fps:g} fps) and {n} JSON files to {out_dir / input_path.stem}")
    if bad:
        print(f"{len(bad)} unreadable frames (not in the video):")
        for line in bad:
            print(f"  {line}")
        raise SystemExit(1)
    if written is None:
        raise SystemExit(f"input={input_path}: no frames")
    return written


def predict(cfg: DictConfig) -> list[Path]:
    """Run the checkpoint on every image of ``cfg.input``; returns the overlays written. Raises
    ``SystemExit(1)`` after processing the rest when some images could not be read."""
    import torch

    from augment.io import DiskFullError, write_image, write_json
    from datamodules.apollocar3d import ApolloDataError, read_image
    from vusnet.config_checks import PREDICT_CHECKS, check_config, probability

    check_config(cfg, [*PREDICT_CHECKS, ("pair_thresh", probability)])
    input_path, out_dir = Path(cfg.input), Path(cfg.output)
    if is_video(input_path) or (input_path.is_dir() and cfg.get("video", False)):
        return [predict_video(cfg, input_path, out_dir)]
    images = list_images(input_path)
    targets = output_paths(images, input_path, out_dir)
    model = load_predictor(cfg)
    pair_thresh = _pair_thresh(cfg)
    overlays, jsons, bad = [], [], []
    for path, (overlay_path, json_path) in zip(images, targets, strict=True):
        try:
            image = read_image(path)
        except ApolloDataError as e:
            bad.append(str(e))
            print(f"skipping {e}")
            continue
        if cfg.image_size:
            image = cv2.resize(image, tuple(int(v) for v in cfg.image_size), interpolation=cv2.INTER_AREA)
        tensor = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0)
        pred = infer(model, tensor, cfg.device)
        doc = prediction_doc(
            pred, cfg.score_thresh, pair_thresh, image=str(path), width=image.shape[1], height=image.shape[0]
        )
        try:
            write_image(overlay_path, draw(tensor, pred, cfg.score_thresh, pair_thresh))
            overlays.append(overlay_path)
            write_json(json_path, doc)
            jsons.append(json_path)
        except DiskFullError as e:
            _summary(overlays, jsons, bad, out_dir)
            raise SystemExit(f"stopped: {e}") from None
        pairs = f", {len(doc['vhi'])} VHI pairs >= {pair_thresh}" if "vhi" in doc else ""
        print(f"{path.name}: {len(doc['instances'])} instances >= {cfg.score_thresh}{pairs}")
    _summary(overlays, jsons, bad, out_dir)
    if bad:
        raise SystemExit(1)
    return overlays


def _pair_thresh(cfg: DictConfig) -> float:
    """``pair_thresh`` (VHI pairs drawn and listed; 0.3 where the config has none)."""
    return float(cfg.get("pair_thresh", 0.3))


def _summary(overlays: list[Path], jsons: list[Path], bad: list[str], out_dir: Path) -> None:
    print(f"wrote {len(overlays)} overlays and {len(jsons)} JSON files to {out_dir}")
    if bad:
        print(f"{len(bad)} unreadable images (not processed):")
        for line in bad:
            print(f"  {line}")


@hydra.main(config_path=str(CONF_DIR), config_name="predict", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    predict(cfg)


def main() -> None:
    from vusnet.signals import handled

    with handled():
        _hydra_main()


if __name__ == "__main__":
    main()
