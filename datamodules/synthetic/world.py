"""Build the synthetic world on disk (see the package docstring for the layout)."""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import logging
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from augment.camera import APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, model_to_camera, scale_intrinsics
from augment.io import (
    ImageReadError,
    atomic_open,
    copy_file,
    fsync_paths,
    remove_temporaries,
    write_bytes,
    write_json,
    write_text,
)
from augment.io import read_image as strict_read_image
from augment.masks import bbox_from_mask
from augment.parts import PartAnnotation, load_parts, save_parts
from augment.raster import rasterize
from augment.vocab import (
    CATEGORIES,
    CATEGORY_PERSON,
    LIGHT_STATE_PARTS,
    PART_NAMES,
    PART_OPEN_STATE,
    category_from_states,
)
from datamodules.apollo_models import APOLLO_CAR_MODELS
from datamodules.apollocar3d import CarPose, load_car_model, read_image, save_car_model, save_car_poses
from datamodules.synthetic.cars import BODY_KINDS, make_car, real_model_materials
from datamodules.synthetic.poses import PoseDistribution, load_real_poses
from datamodules.synthetic.render import CarAsset, CarInstance, RenderResult, Scene, render_scene
from datamodules.synthetic.scene import sample_scene

log = logging.getLogger(__name__)

#: Bumped when the output of the same settings changes (part of the cache key).
WORLD_FORMAT_VERSION = 2  # 2: paired renders also light a lamp (lit.png, lamp_mask.png)

_SPLIT_CODE = {"train": 0, "test": 1, "paired": 2}


@dataclass
class WorldSettings:
    """Everything the world depends on (the cache key hashes all of it).

    ``resolution`` is (W, H); the default is 1/4 of ApolloCar3D's 3384 x 2710.
    ``models_dir``/``parts_dir``: real ApolloCar3D model JSONs and their ``vusnet-parts/1`` annotations
    (``<parts_dir>/<model>.json``; models without one are rendered but never in an uncommon state).
    ``poses_dir``: real car_poses files, used as they are (image i takes file ``i mod n``).
    ``backgrounds_dir``: photos (jpg/png) used as backgrounds instead of the procedural street.
    """

    num_images: int = 200
    num_test_images: int = 50
    seed: int = 0
    resolution: tuple[int, int] = (846, 677)
    val_fraction: float = 0.1
    num_models: int = 12
    uncommon_fraction: float = 0.5
    cars_per_image: tuple[int, int] = (2, 7)
    min_area: int = 64
    jpeg_quality: int = 95
    paired: bool = False
    num_pairs: int | None = None  # default: num_test_images
    models_dir: str | None = None
    parts_dir: str | None = None
    poses_dir: str | None = None
    backgrounds_dir: str | None = None
    workers: int = 2
    pose_distribution: dict = field(default_factory=dict)  # PoseDistribution overrides
    # VHI people in the test split (opt-in: 0 keeps the build as fast as without): the probability that a
    # test car with an opened door, trunk or bonnet gets a person interacting with it (augment.human;
    # needs the body asset, built on first use). At most ``max_people`` per image.
    people_fraction: float = 0.0
    max_people: int = 2
    # Bystanders in the test split (opt-in likewise): the probability that a test image gets people standing
    # or walking beside its cars (closed or opened, clear of the opened parts) without interacting, then
    # 1..max_bystanders of them; person labels with keypoints and no interaction record.
    bystander_fraction: float = 0.0
    max_bystanders: int = 2

    @classmethod
    def from_dict(cls, d: dict) -> WorldSettings:
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown synthetic world settings {sorted(unknown)} (expected some of {sorted(known)})")
        d = dict(d)
        for key in ("resolution", "cars_per_image"):
            if key in d and d[key] is not None:
                v = d[key]
                if isinstance(v, str):
                    v = [int(x) for x in v.replace("x", ",").split(",")]
                v = tuple(int(x) for x in v)
                if len(v) != 2:
                    raise ValueError(f"setting {key!r} must be two integers, got {d[key]!r}")
                d[key] = v
        for key in ("models_dir", "parts_dir", "poses_dir", "backgrounds_dir"):
            if d.get(key) is not None:
                d[key] = str(d[key])
        d["pose_distribution"] = dict(d.get("pose_distribution") or {})
        return cls(**d)

    def cache_key(self) -> str:
        d = asdict(self)
        d.pop("workers")  # output does not depend on the number of processes
        if not d["people_fraction"]:  # worlds without people are the same as before these settings existed
            d.pop("people_fraction")
            d.pop("max_people")
        if not d["bystander_fraction"]:  # likewise for worlds without bystanders
            d.pop("bystander_fraction")
            d.pop("max_bystanders")
        d["format"] = WORLD_FORMAT_VERSION
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=list).encode()).hexdigest()[:20]


# ----------------------------------------------------------------------------------------------- assets


@dataclass
class _Assets:
    assets: list[CarAsset]
    stateful: list[bool]
    names: dict[int, str]
    types: dict[int, str]
    sources: dict[int, Path | None]  # model file to copy (real models) or None (written from the mesh)


def _make_assets(s: WorldSettings) -> _Assets:
    assets, stateful, names, types, sources = [], [], {}, {}, {}
    if s.models_dir:
        name_to_id = {name: i for i, (name, _) in APOLLO_CAR_MODELS.items()}
        files = sorted(Path(s.models_dir).glob("*.json"))
        if not files:
            raise FileNotFoundError(f"{s.models_dir}: models_dir holds no car model *.json files")
        next_id = 1000
        for f in files:
            model = load_car_model(f)
            car_id = name_to_id.get(model.name)
            if car_id is None:
                car_id, next_id = next_id, next_id + 1
            parts = None
            if s.parts_dir and (Path(s.parts_dir) / f"{model.name}.json").is_file():
                parts = load_parts(Path(s.parts_dir) / f"{model.name}.json", num_faces=len(model.faces))
            ann = parts or PartAnnotation(model=model.name, frame={}, parts={})
            assets.append(CarAsset(car_id, model, ann, real_model_materials(model, parts)))
            stateful.append(parts is not None and bool(parts.parts))
            names[car_id], types[car_id], sources[car_id] = model.name, model.car_type, f
    else:
        rng = np.random.default_rng(np.random.SeedSequence([s.seed, 99]))
        for i in range(s.num_models):
            kind = BODY_KINDS[i % len(BODY_KINDS)]
            name = f"synth-{kind}-{i:02d}"
            car = make_car(kind, rng, name)
            assets.append(CarAsset(i, car.model, car.parts, car.materials))
            stateful.append(True)
            names[i], types[i], sources[i] = name, car.model.car_type, None
    return _Assets(assets, stateful, names, types, sources)


def _backgrounds(s: WorldSettings) -> list[Path]:
    if not s.backgrounds_dir:
        return []
    files = sorted(p for p in Path(s.backgrounds_dir).iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if not files:
        raise FileNotFoundError(f"{s.backgrounds_dir}: backgrounds_dir holds no .jpg/.png photos")
    return files


# ------------------------------------------------------------------------------------------------ scenes


_WORKER: dict = {}


def _die_with_parent() -> None:
    """Linux: have this worker process get SIGTERM when the process that started it dies, so a build
    killed with SIGKILL leaves no orphaned workers (elsewhere a no-op)."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG = 1


def _init_worker(settings: WorldSettings, assets: _Assets | None = None, worker: bool = False):
    if worker:
        import signal

        # A forked worker inherits the parent's handlers (vusnet.signals raises on SIGTERM, which a worker's
        # job loop would catch and go on): the parent stops the workers, so SIGTERM ends one at once and
        # Ctrl-C (sent to the whole process group) is left to the parent.
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        _die_with_parent()
    _WORKER["s"] = settings
    _WORKER["assets"] = assets if assets is not None else _make_assets(settings)
    _WORKER["real_poses"] = load_real_poses(settings.poses_dir) if settings.poses_dir else None
    _WORKER["backgrounds"] = _backgrounds(settings)


def _scene_for(split: str, index: int) -> Scene:
    s: WorldSettings = _WORKER["s"]
    A: _Assets = _WORKER["assets"]
    rng = np.random.default_rng(np.random.SeedSequence([s.seed, _SPLIT_CODE[split], index]))
    W, H = s.resolution
    K = scale_intrinsics(APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, (W, H))
    real = _WORKER["real_poses"]
    poses = real[index % len(real)] if real else None
    bgs = _WORKER["backgrounds"]
    bg = None
    if bgs:
        bg = cv2.resize(read_image(bgs[int(rng.integers(len(bgs)))]), (W, H), interpolation=cv2.INTER_AREA)
    dist = PoseDistribution(**s.pose_distribution)
    frac = s.uncommon_fraction if split == "test" else 0.0
    return sample_scene(
        rng,
        A.assets,
        K,
        (W, H),
        dist,
        uncommon_fraction=frac,
        cars_per_image=s.cars_per_image,
        real_poses=poses,
        background=bg,
        stateful=A.stateful,
    )


def _visible_rate(car: CarInstance, scene: Scene, visible: int) -> float:
    W, H = scene.size
    r = rasterize(model_to_camera(car.asset.opened_vertices(car.opened), car.pose), car.asset.faces, scene.K, H, W)
    full = int(r.mask().sum())
    return float(visible / full) if full else 0.0


def _car_poses(scene: Scene, res: RenderResult) -> list[CarPose]:
    out = []
    for car, m in zip(scene.cars, res.instance_masks, strict=True):
        area = int(m.sum())
        out.append(
            CarPose(
                car_id=car.asset.car_id,
                pose=np.asarray(car.pose, dtype=np.float64),
                area=float(area),
                visible_rate=_visible_rate(car, scene, area),
            )
        )
    return out


def _encode_jpg(image: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def _encode_png(image: np.ndarray) -> bytes:
    img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _coco_annotations(scene: Scene, res: RenderResult, min_area: int) -> list[dict]:
    from datamodules.vus_coco import encode_mask

    anns = []
    for i, (car, m, pm) in enumerate(zip(scene.cars, res.instance_masks, res.part_masks, strict=True)):
        area = int(m.sum())
        if area < min_area:
            continue
        states = car.state_vector()
        anns.append(
            {
                "category_id": category_from_states(states),
                "bbox": list(bbox_from_mask(m)),
                "segmentation": encode_mask(m),
                "area": float(area),
                "iscrowd": 0,
                "segmentation_part": encode_mask(pm) if pm.any() else [],
                "states": [int(x) for x in states],
                "car_id": int(car.asset.car_id),
                "pose": [float(x) for x in car.pose],
                "car_index": i,
                "opened_parts": {k: float(np.rad2deg(v)) for k, v in car.opened.items()},
                "lights": list(car.lights),
            }
        )
    return anns


def _render_job(job: tuple[str, int, str]) -> dict:
    """Render one image; returns file payloads (bytes) and labels, written by the parent in order."""
    split, index, image_id = job
    s: WorldSettings = _WORKER["s"]
    scene = _scene_for(split, index)
    if split == "paired":
        return _paired_job(scene, index, image_id)
    res = render_scene(scene)
    with_people = split == "test" and (s.people_fraction > 0 or s.bystander_fraction > 0)
    people = _add_people(scene, res, index) if with_people else []
    out = {
        "split": split,
        "image_id": image_id,
        "jpg": _encode_jpg(res.image, s.jpeg_quality),
        "cars": _car_poses(scene, res),
    }
    if split == "test":
        out["annotations"] = _coco_annotations(scene, res, s.min_area) + _person_annotations(people, s.min_area)
    return out


def _add_people(scene: Scene, res: RenderResult, index: int) -> list:
    """People interacting with the truly opened parts of the test cars (``people_fraction``), then bystanders
    (``bystander_fraction``), drawn into ``res.image``; the cars' instance and part masks lose the pixels a
    person hides."""
    from types import SimpleNamespace

    from augment.human.synth import add_people
    from augment.raster import Raster

    s: WorldSettings = _WORKER["s"]
    A: _Assets = _WORKER["assets"]
    rng = np.random.default_rng(np.random.SeedSequence([s.seed, _SPLIT_CODE["test"], index, 3]))
    cars = [
        SimpleNamespace(
            vertices=c.asset.model.vertices,
            faces=c.asset.model.faces,
            pose=c.pose,
            parts=c.asset.parts,
            model=A.names[c.asset.car_id],
        )
        for c in scene.cars
    ]
    opened = [(i, part, angle) for i, c in enumerate(scene.cars) for part, angle in c.opened.items()]
    # Occluders are the cars and roadside structures; the road and sky are behind any person on the road.
    r = res.raster
    solid = r.mesh_id >= 0
    state = Raster.empty(*r.depth.shape)
    state.depth[solid] = r.depth[solid]
    state.mesh_id[solid] = r.mesh_id[solid]
    image = res.image.copy()
    people = add_people(
        image,
        state,
        scene.K,
        cars,
        opened,
        s.people_fraction,
        rng,
        scene.env,
        max_people=s.max_people,
        p_bystander=s.bystander_fraction,
        max_bystanders=s.max_bystanders,
    )
    res.image[:] = image
    for p in people:
        hidden = p.mask | p.object_mask
        for i in range(len(scene.cars)):
            res.instance_masks[i] &= ~hidden
            res.part_masks[i] &= ~hidden
    return people


def _person_annotations(people: list, min_area: int) -> list[dict]:
    """VUS-format person annotations; ``interaction.vehicle`` is resolved to the car's id when written (a
    bystander has no ``interaction``)."""
    from datamodules.vus_coco import encode_mask

    anns = []
    for p in people:
        if p.area < min_area:
            continue
        kp = np.asarray(p.keypoints, dtype=np.float64)
        ann = {
            "category_id": CATEGORY_PERSON,
            "bbox": [float(v) for v in p.bbox],
            "segmentation": encode_mask(p.mask),
            "area": float(p.area),
            "iscrowd": 0,
            "keypoints": [v for x, y, vis in kp for v in (float(x), float(y), int(vis))],
            "num_keypoints": int((kp[:, 2] > 0).sum()),
        }
        if not p.bystander:
            ann["interaction"] = {"vehicle_car_index": int(p.car_index), "part": p.part, "label": p.label}
        anns.append(ann)
    return anns


def _paired_job(scene: Scene, index: int, pair_id: str) -> dict:
    """Closed scene + the same scene with one car's movable part opened (same lighting and noise)."""
    s: WorldSettings = _WORKER["s"]
    A: _Assets = _WORKER["assets"]
    rng = np.random.default_rng(np.random.SeedSequence([s.seed, _SPLIT_CODE["paired"], index, 1]))
    for car in scene.cars:
        car.opened, car.lights = {}, ()
    closed = render_scene(scene)
    areas = np.array([m.sum() for m in closed.instance_masks], dtype=np.float64)
    candidates = [i for i, c in enumerate(scene.cars) if c.asset.parts.movable() and areas[i] >= max(s.min_area, 400)]
    if not candidates:
        candidates = [i for i, c in enumerate(scene.cars) if c.asset.parts.movable()]
    if not candidates:
        return {"split": "paired", "image_id": pair_id, "skip": True}
    target = max(candidates, key=lambda i: (areas[i], -i)) if rng.random() < 0.7 else int(rng.choice(candidates))
    car = scene.cars[target]
    part = str(rng.choice(car.asset.parts.movable()))
    lo, hi = car.asset.parts.parts[part].angle_range_deg
    angle = float(np.deg2rad(rng.uniform(max(lo, hi / 3), hi)))
    car.opened = {part: angle}
    opened = render_scene(scene)
    lit = _lit_render(scene, target, index)
    hinge = car.asset.parts.parts[part].hinge
    meta = {
        "format": "vusnet-synth-pair/1",
        "pair_id": pair_id,
        "image_size": list(scene.size),
        "K": np.asarray(scene.K).tolist(),
        "car_index": target,
        "car_id": int(car.asset.car_id),
        "model": A.names[car.asset.car_id],
        "pose": [float(x) for x in car.pose],
        "part": part,
        "state_item": PART_OPEN_STATE[part],
        "angle_deg": float(np.rad2deg(angle)),
        "angle_rad": angle,
        "hinge": {"origin": hinge.origin.tolist(), "direction": hinge.direction.tolist()},
        "sun_direction": scene.env.sun_direction.tolist(),
        "sun_irradiance": scene.env.sun_irradiance.tolist(),
        "cars": [{"car_id": int(c.asset.car_id), "pose": [float(x) for x in c.pose]} for c in scene.cars],
        "light": None if lit is None else lit[0],
    }
    extra = {} if lit is None else {"lit": _encode_png(lit[1]), "lamp_mask": _encode_png(lit[2].astype(np.uint8) * 255)}
    return {
        **extra,
        "split": "paired",
        "image_id": pair_id,
        "meta": meta,
        "closed": _encode_png(closed.image),
        "opened": _encode_png(opened.image),
        "instance_closed": _encode_png(closed.instance_masks[target].astype(np.uint8) * 255),
        "instance_opened": _encode_png(opened.instance_masks[target].astype(np.uint8) * 255),
        "part_mask": _encode_png(opened.part_masks[target].astype(np.uint8) * 255),
    }


def _lit_render(scene: Scene, target: int, index: int) -> tuple[str, np.ndarray, np.ndarray] | None:
    """The opened scene again with one light state of the target car on (drawn from its own seed stream, so
    the closed and opened renders are those of a world without it): ``(item, image, lamp mask)``, the mask
    being the lit lamps' visible front faces. None when the car has no lamp for any light state."""
    s: WorldSettings = _WORKER["s"]
    car = scene.cars[target]
    have = car.asset.parts.parts
    items = [item for item, parts in LIGHT_STATE_PARTS.items() if all(p in have for p in parts)]
    if not items:
        return None
    rng = np.random.default_rng(np.random.SeedSequence([s.seed, _SPLIT_CODE["paired"], index, 2]))
    item = str(rng.choice(items))
    car.lights = (item,)
    try:
        res = render_scene(scene)
    finally:
        car.lights = ()
    r = res.raster
    ids = [PART_NAMES.index(p) for p in LIGHT_STATE_PARTS[item]]
    own = (r.mesh_id == target) & (r.face_id >= 0) & ~r.backface
    lamp = np.zeros(own.shape, dtype=bool)
    lamp[own] = np.isin(car.asset.face_part[r.face_id[own]], ids)
    return item, res.image, lamp


# ------------------------------------------------------------------------------------------------ build


def _image_ids(s: WorldSettings) -> list[tuple[str, int, str]]:
    jobs = [("train", i, f"synth_{i:06d}_Camera_5") for i in range(s.num_images)]
    jobs += [("test", i, f"synthtest_{i:06d}_Camera_5") for i in range(s.num_test_images)]
    if s.paired:
        n = s.num_test_images if s.num_pairs is None else s.num_pairs
        jobs += [("paired", i, f"pair_{i:06d}") for i in range(n)]
    return jobs


def _write_static(out: Path, s: WorldSettings, A: _Assets) -> None:
    (out / "car_models_json").mkdir(parents=True, exist_ok=True)
    (out / "parts").mkdir(exist_ok=True)
    for asset in A.assets:
        name = A.names[asset.car_id]
        src = A.sources[asset.car_id]
        if src is None:
            save_car_model(asset.model, out / "car_models_json" / f"{name}.json")
        else:
            copy_file(src, out / "car_models_json" / f"{name}.json")
        if asset.parts.parts:
            save_parts(asset.parts, out / "parts" / f"{name}.json")
    with atomic_open(out / "car_models.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["id", "name", "category"])
        for car_id in sorted(A.names):
            w.writerow([car_id, A.names[car_id], A.types[car_id]])


#: File a world folder holds while it is being built; an interrupted build leaves it (see :func:`build_world`).
PARTIAL_MARKER = ".vusnet-partial-world"


class WorldExistsError(FileExistsError):
    """``out`` already holds something; the message says what and how to replace it."""


def _prepare_out(out: Path, overwrite: bool) -> None:
    """Make ``out`` an empty folder marked partial; refuse to touch a folder that is not a world."""
    if out.exists() and not out.is_dir():
        raise WorldExistsError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        partial = (out / PARTIAL_MARKER).is_file()
        is_world = partial or (out / "world.json").is_file()
        if not overwrite or not is_world:
            if partial:
                what = f"a partial world from an interrupted build is there (marker {PARTIAL_MARKER})"
            elif is_world:
                what = "a complete world is already there"
            else:
                what = "the folder exists and is not empty (and is not a world: it is never deleted)"
            hint = "; rerun with overwrite=true to replace it" if is_world else "; choose another out="
            raise WorldExistsError(f"{out}: {what}{hint}")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / PARTIAL_MARKER, "incomplete world: the build that wrote this folder did not finish\n")


def _stop_pool(ex: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the workers now (an interrupted build waits for none of them).

    A worker ended while it was sending a result leaves half a message in the result pipe. The pool's
    manager thread then waits in that read for the rest, which never comes, and the interpreter joins
    that thread at exit: the process would hang after the signal. So once the workers are gone, the
    parent closes its own end of the pipe's writing side. The read then meets the end of the pipe,
    the pool counts itself broken, and its thread ends."""
    procs = list((getattr(ex, "_processes", None) or {}).values())  # no public API before Python 3.14
    manager = getattr(ex, "_executor_manager_thread", None)  # shutdown() drops these three references
    writer = getattr(getattr(ex, "_result_queue", None), "_writer", None)
    ex.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)
        if proc.is_alive():  # a worker that ignores SIGTERM still holds the pipe open
            proc.kill()
            proc.join(timeout=5)
    if manager is None:
        return
    manager.join(timeout=1)
    if manager.is_alive() and writer is not None:
        with contextlib.suppress(OSError):
            writer.close()
        manager.join(timeout=5)


def build_world(out_dir: str | Path, progress: bool = True, overwrite: bool = False, **settings) -> Path:
    """Build the synthetic world into ``out_dir``. Returns its path.

    ``settings`` are :class:`WorldSettings` fields. Output is byte-identical for the same settings,
    whatever ``workers`` is. ``out_dir`` must be absent or empty; ``overwrite=True`` replaces a world (a
    complete one, or a partial one an interrupted build left, marked by :data:`PARTIAL_MARKER`) but never
    another folder. The marker is removed when the build is complete and on disk; on any error or
    signal the worker processes are stopped and the marker stays.
    """
    s = WorldSettings.from_dict(settings)
    out = Path(out_dir)
    _prepare_out(out, overwrite)
    try:
        _build_into(out, s, progress)
    except BaseException:  # the marker stays; a signal can leave an atomic write's temporary file
        remove_temporaries(out)
        raise
    return out


def _build_into(out: Path, s: WorldSettings, progress: bool) -> None:
    """The body of :func:`build_world`, into the prepared (marked) folder ``out``."""
    t0 = time.perf_counter()
    _init_worker(s)
    A: _Assets = _WORKER["assets"]
    _write_static(out, s, A)
    for d in ("images", "car_poses", "split", "test/images", "test/car_poses"):
        (out / d).mkdir(parents=True, exist_ok=True)
    jobs = _image_ids(s)
    W, H = s.resolution
    train_ids, test_images, annotations = [], [], []
    unsynced: list[Path] = []
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is a declared dependency; degrade to no bar
        tqdm = None
    bar = tqdm(total=len(jobs), desc="synth", unit="img", disable=not progress) if tqdm else None

    def consume(r: dict) -> None:
        split, image_id = r["split"], r["image_id"]
        if split == "train":
            write_bytes(out / "images" / f"{image_id}.jpg", r["jpg"], fsync=False)
            save_car_poses(r["cars"], out / "car_poses" / f"{image_id}.json", fsync=False)
            unsynced.extend([out / "images" / f"{image_id}.jpg", out / "car_poses" / f"{image_id}.json"])
            train_ids.append(image_id)
        elif split == "test":
            write_bytes(out / "test/images" / f"{image_id}.jpg", r["jpg"], fsync=False)
            save_car_poses(r["cars"], out / "test/car_poses" / f"{image_id}.json", fsync=False)
            unsynced.extend([out / "test/images" / f"{image_id}.jpg", out / "test/car_poses" / f"{image_id}.json"])
            img_id = len(test_images) + 1
            test_images.append({"id": img_id, "file_name": f"test/images/{image_id}.jpg", "width": W, "height": H})
            car_ids = {}
            for a in r["annotations"]:
                inter = a.get("interaction")
                if inter is not None:  # a person: name its car by annotation id (dropped if the car was not kept)
                    if inter["vehicle_car_index"] not in car_ids:
                        continue
                    a = {
                        **a,
                        "interaction": {
                            "vehicle": car_ids[inter["vehicle_car_index"]],
                            "part": inter["part"],
                            "label": inter["label"],
                        },
                    }
                annotations.append({"id": len(annotations) + 1, "image_id": img_id, **a})
                if "car_index" in a:
                    car_ids[a["car_index"]] = len(annotations)
        elif not r.get("skip"):
            d = out / "paired" / image_id
            d.mkdir(parents=True, exist_ok=True)
            for key in ("closed", "opened", "instance_closed", "instance_opened", "part_mask", "lit", "lamp_mask"):
                if key not in r:  # lit / lamp_mask: only for a car with lamps
                    continue
                write_bytes(d / f"{key}.png", r[key], fsync=False)
                unsynced.append(d / f"{key}.png")
            write_json(d / "opening.json", r["meta"], indent=1, fsync=False)
            unsynced.append(d / "opening.json")
        if bar is not None:
            bar.update(1)

    if s.workers > 1 and len(jobs) > 4:
        ex = ProcessPoolExecutor(max_workers=s.workers, initializer=_init_worker, initargs=(s, A, True))
        try:
            for r in ex.map(_render_job, jobs, chunksize=4):
                consume(r)
        except BaseException:  # an error, or vusnet.signals.Terminated on SIGTERM/SIGINT
            _stop_pool(ex)
            raise
        ex.shutdown(wait=True)
    else:
        for job in jobs:
            consume(_render_job(job))
    if bar is not None:
        bar.close()
    n_val = int(round(len(train_ids) * s.val_fraction)) if len(train_ids) > 1 else 0
    val_ids = train_ids[len(train_ids) - n_val :] if n_val else []
    tr_ids = train_ids[: len(train_ids) - n_val]
    write_text(out / "split" / "train.txt", "".join(f"{i}.jpg\n" for i in tr_ids))
    write_text(out / "split" / "val.txt", "".join(f"{i}.jpg\n" for i in val_ids))
    write_text(out / "test" / "split" / "test.txt", "".join(f"{Path(im['file_name']).name}\n" for im in test_images))
    coco = {
        "info": {
            "description": "vusnet synthetic world, VUS-format test split (3D-rendered uncommon states)",
            "version": str(WORLD_FORMAT_VERSION),
            "image_root": ".",
        },
        "images": test_images,
        "categories": [dict(c) for c in CATEGORIES],
        "annotations": annotations,
    }
    write_json(out / "vus_test.json", coco, separators=(",", ":"))
    settings_doc = asdict(s)
    settings_doc.pop("workers")
    if not s.bystander_fraction:  # a world without bystanders is written as before the setting existed
        settings_doc.pop("bystander_fraction")
        settings_doc.pop("max_bystanders")
    write_json(out / "world.json", {"format": WORLD_FORMAT_VERSION, "settings": settings_doc}, indent=1, default=list)
    fsync_paths(unsynced)  # the bulk files were written without fsync: on disk before the world counts as whole
    (out / PARTIAL_MARKER).unlink()
    log.info(
        "synthetic world: %d train/val + %d test images in %.1f s -> %s",
        len(train_ids),
        len(test_images),
        time.perf_counter() - t0,
        out,
    )


def ensure_world(settings: dict | None = None, cache_root: str | Path | None = None, progress: bool = True) -> Path:
    """The world for ``settings``, built once under ``cache_root/<hash of the settings>`` and reused.

    The build goes to a temporary sibling folder that is renamed into place when complete, so an
    interrupted build never leaves a half world behind and concurrent builders agree on the result.
    """
    from augment.paths import cache_dir

    s = WorldSettings.from_dict(dict(settings or {}))
    root = Path(cache_root) if cache_root is not None else cache_dir("synth")
    final = root / s.cache_key()
    if (final / "world.json").is_file():
        return final
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".tmp-{s.cache_key()}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        build_world(tmp, progress=progress, **asdict(s))
        try:
            os.rename(tmp, final)
        except OSError:
            if not (final / "world.json").is_file():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final


# ----------------------------------------------------------------------------------------------- pairs


@dataclass
class PairedSample:
    """One paired render: ``closed``/``opened`` (H, W, 3) uint8 RGB of the same scene and lighting, the
    target car's instance masks in both, the opened part's visible mask, and ``opening`` (opening.json).
    ``lit``: the opened scene with the light state ``opening["light"]`` of the target car on, and
    ``lamp_mask`` the lit lamps' visible pixels (None when the car has no lamps)."""

    pair_id: str
    closed: np.ndarray
    opened: np.ndarray
    instance_closed: np.ndarray
    instance_opened: np.ndarray
    part_mask: np.ndarray
    opening: dict
    lit: np.ndarray | None = None
    lamp_mask: np.ndarray | None = None


def load_pair(pair_dir: str | Path) -> PairedSample:
    d = Path(pair_dir)
    meta_path = d / "opening.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path}: missing (not a paired-render folder)")
    meta = json.loads(meta_path.read_text())

    def mask(name):
        try:
            return strict_read_image(d / f"{name}.png", cv2.IMREAD_GRAYSCALE) > 127
        except ImageReadError as e:
            raise FileNotFoundError(str(e)) from None

    return PairedSample(
        pair_id=meta["pair_id"],
        closed=read_image(d / "closed.png"),
        opened=read_image(d / "opened.png"),
        instance_closed=mask("instance_closed"),
        instance_opened=mask("instance_opened"),
        part_mask=mask("part_mask"),
        opening=meta,
        lit=read_image(d / "lit.png") if meta.get("light") else None,
        lamp_mask=mask("lamp_mask") if meta.get("light") else None,
    )


def load_pairs(world_dir: str | Path) -> list[PairedSample]:
    """All paired renders of a world built with ``paired=true``, sorted by pair id."""
    root = Path(world_dir) / "paired"
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no paired/ folder (build the world with paired=true)")
    return [load_pair(p) for p in sorted(root.iterdir()) if p.is_dir()]
