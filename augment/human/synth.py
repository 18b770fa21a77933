"""VHI data synthesis: add one articulated, textured human interacting with an opened part of a car.

Entry point :func:`add_human`. The car is given in its model frame with its pose (``R_g``, ``t_g`` of
``augment.camera.pose_to_rt``) and its part annotation; the part must already be opened by ``angle`` in
the image (the VUS edit did that) and in ``depth`` (the scene's depth buffer, every car rasterised, the
opened part included). Steps (per-stage times in ``HumanResult.timings``, milliseconds):

``pose``     motion frame, body shape, coarse placement, arm IK, car-collision rejection (placement.py)
``texture``  a procedural texture from the database (texture.py)
``raster`` / ``shade`` / ``shadow``  rendering and compositing (render.py)
``labels``   mask, box, keypoints with visibility, updated car mask, interaction record
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from augment.human.body import BodyModel, load_body_model
from augment.human.motion import MOTION_PARTS, sample_motion
from augment.human.placement import CarCollider, CarSolid, Placement, PlacementConfig, place_body
from augment.human.render import keypoint_labels, mask_bbox, render_human
from augment.human.texture import sample_texture
from augment.parts import PartAnnotation
from augment.shading import EnvMap


@dataclass
class VehicleInScene:
    """A car of the scene: closed mesh in its model frame, its pose, its part annotation.

    Attributes:
        name: model name (the collider cache key).
        vertices: (V, 3) model frame, metres (closed state, as stored). faces: (F, 3) 0-based.
        R_g, t_g: model -> camera, ``X = R_g v + t_g`` (``augment.camera.pose_to_rt``).
        parts: the model's part annotation.
        annotation_id: the car's annotation id in the output dataset (the interaction's ``vehicle``).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    R_g: np.ndarray
    t_g: np.ndarray
    parts: PartAnnotation
    annotation_id: int | None = None


@dataclass
class HumanConfig:
    """Parameters of :func:`add_human`."""

    placement: PlacementConfig = field(default_factory=PlacementConfig)
    texture_size: int = 256
    shadow_strength: float = 0.55
    luggage_colours: tuple = ((0.05, 0.05, 0.06), (0.35, 0.05, 0.05), (0.10, 0.15, 0.35), (0.45, 0.45, 0.47))
    asset: str | None = None  # body asset path (None: the default cache)


@dataclass
class HumanResult:
    """One synthesised human.

    Attributes:
        image: (H, W, 3) uint8 with the person (and case) drawn in.
        depth: (H, W) float32 scene depth including the person (for adding more people).
        person_mask: (H, W) bool visible person pixels. object_mask: visible luggage pixels.
        bbox: COCO ``[x, y, w, h]`` of the visible person.
        keypoints: (17, 3) COCO ``[x, y, v]`` (v: 2 visible, 1 occluded by the scene, 0 outside).
        interaction: ``{"vehicle": annotation id, "part": part, "label": motion}`` (DESIGN.md).
        car_mask: the car's mask minus what the person and luggage hide (None when none was given).
        placement: the 3D placement (car model frame) for inspection and tests.
        vertices_cam: (V, 3) the posed body in the camera frame.
        timings: stage -> milliseconds.
    """

    image: np.ndarray
    depth: np.ndarray
    person_mask: np.ndarray
    object_mask: np.ndarray
    bbox: list[float]
    keypoints: np.ndarray
    interaction: dict
    car_mask: np.ndarray | None
    placement: Placement
    vertices_cam: np.ndarray
    timings: dict[str, float]


_SOLIDS: OrderedDict[tuple, CarSolid] = OrderedDict()
_COLLIDERS: OrderedDict[tuple, CarCollider] = OrderedDict()


def _model_key(car: VehicleInScene) -> tuple:
    # Procedural models of different worlds can share name and topology: key on the geometry too.
    v = np.ascontiguousarray(car.vertices[:: max(1, len(car.vertices) // 64)], dtype=np.float64)
    return car.name, len(car.vertices), len(car.faces), hash(v.tobytes())


def _cached(cache: OrderedDict, key: tuple, build, max_cached: int):
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    value = cache[key] = build()
    while len(cache) > max_cached:
        cache.popitem(last=False)
    return value


def car_solid(car: VehicleInScene, max_cached: int = 96) -> CarSolid:
    """The voxelised solid of ``car``'s model, cached per model (~150 ms to build, ~1.5 MB each; 96 hold
    every ApolloCar3D model), shared by the colliders of its parts."""
    return _cached(_SOLIDS, _model_key(car), lambda: CarSolid(car.vertices, car.faces), max_cached)


def car_collider(car: VehicleInScene, part: str, max_cached: int = 32) -> CarCollider:
    """The collider of ``car`` with ``part`` movable, cached per (model, part); a miss builds only the
    part's samples and free space on the model's cached :func:`car_solid`."""

    def build():
        p = car.parts.parts[part]
        return CarCollider(
            car.vertices,
            car.faces,
            p.faces,
            p.hinge.origin,
            p.hinge.direction,
            opening_depth=0.0 if part.startswith("door") else 0.35,
            solid=car_solid(car),
        )

    return _cached(_COLLIDERS, _model_key(car) + (part,), build, max_cached)


def motions_for(part: str) -> list[str]:
    """Interaction labels that apply to ``part``."""
    return [m for m, parts in MOTION_PARTS.items() if part in parts]


def add_human(
    image: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    car: VehicleInScene,
    part: str,
    angle: float,
    env: EnvMap | None,
    rng: np.random.Generator,
    config: HumanConfig | None = None,
    motion: str | None = None,
    car_mask: np.ndarray | None = None,
    body: BodyModel | None = None,
    inplace: bool = False,
) -> HumanResult:
    """Add a person interacting with ``car``'s opened ``part`` (opened by ``angle`` radians).

    Args:
        image: (H, W, 3) uint8 sRGB, the (edited) scene. depth: (H, W) float32 scene depth, inf empty.
        K: (3, 3) intrinsics of ``image``.
        car: the car (see :class:`VehicleInScene`). part: a movable part name present in ``car.parts``.
        env: the scene's environment map (the VUS edit's), or None for a default clear sky.
        rng: the only randomness; the same seed gives the same sample.
        motion: interaction label (``get_in`` ...); None draws one that fits ``part``.
        car_mask: (H, W) bool visible mask of this car, updated where the person hides it.
        inplace: draw the person into ``image`` and ``depth`` themselves (the result's ``image`` and
            ``depth`` are these arrays), for callers that own them; otherwise they are left unchanged.
    Raises:
        augment.human.placement.PlacementError: no placement passed the reach and collision tests.
    """
    cfg = config or HumanConfig()
    body = body or load_body_model(cfg.asset)
    if part not in car.parts.parts:
        raise KeyError(f"car {car.name!r} has no annotated part {part!r}; it has {sorted(car.parts.parts)}")
    options = motions_for(part)
    if motion is None:
        if not options:
            raise ValueError(f"no interaction motion applies to part {part!r}")
        motion = options[int(rng.integers(len(options)))]
    elif motion not in options:
        raise ValueError(f"motion {motion!r} does not apply to part {part!r}; expected one of {options}")
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    collider = car_collider(car, part)
    placement = place_body(
        body,
        lambda r: sample_motion(motion, r, body.num_shape),
        car.vertices,
        car.faces,
        car.parts,
        part,
        angle,
        rng,
        collider,
        cfg.placement,
    )
    t1 = time.perf_counter()
    texture, _ = sample_texture(body, rng, cfg.texture_size)
    lug_alb = np.asarray(cfg.luggage_colours[int(rng.integers(len(cfg.luggage_colours)))], dtype=np.float64)
    t2 = time.perf_counter()
    timings["pose"] = (t1 - t0) * 1e3
    timings["texture"] = (t2 - t1) * 1e3

    R, t = np.asarray(car.R_g, dtype=np.float64), np.asarray(car.t_g, dtype=np.float64)
    verts_cam = placement.body.vertices @ R.T + t
    luggage = None
    if placement.luggage_vertices is not None:
        luggage = (placement.luggage_vertices @ R.T + t, placement.luggage_faces, lug_alb)
    up_cam = R @ np.asarray(car.parts.frame["up"], dtype=np.float64)
    up_cam /= np.linalg.norm(up_cam)
    ground_point = t + R @ (placement.ground * np.asarray(car.parts.frame["up"], dtype=np.float64))
    ground_cam = (up_cam, float(up_cam @ ground_point))
    tk = time.perf_counter()
    kp = keypoint_labels(placement.body.keypoints @ R.T + t, K, depth)  # against the scene without the person
    tk = time.perf_counter() - tk
    rendered = render_human(
        image,
        depth,
        K,
        verts_cam,
        body.faces,
        body.uv,
        body.face_uv,
        texture,
        ground_cam,
        env,
        luggage,
        cfg.shadow_strength,
        timings,
        inplace=inplace,
    )

    t3 = time.perf_counter()
    new_car_mask = None
    if car_mask is not None:
        new_car_mask = car_mask & ~(rendered.person_mask | rendered.object_mask)
    result = HumanResult(
        image=rendered.image,
        depth=rendered.depth,
        person_mask=rendered.person_mask,
        object_mask=rendered.object_mask,
        bbox=mask_bbox(rendered.person_mask),
        keypoints=kp,
        interaction={"vehicle": car.annotation_id, "part": part, "label": motion},
        car_mask=new_car_mask,
        placement=placement,
        vertices_cam=verts_cam,
        timings=timings,
    )
    timings["labels"] = (time.perf_counter() - t3 + tk) * 1e3
    timings["total"] = (time.perf_counter() - t0) * 1e3
    return result


def opened_car_mesh(
    vertices: np.ndarray, faces: np.ndarray, parts: PartAnnotation, part: str, angle: float
) -> tuple[np.ndarray, np.ndarray]:
    """The car with ``part`` turned open by ``angle`` radians about its hinge (model frame).

    The part's faces get their own copies of their vertices (so the body's faces sharing those vertices
    stay put); returns ``(vertices (V + n, 3), faces (F, 3))`` with face indices unchanged in meaning.
    """
    from augment.camera import rotate_about_hinge

    p = parts.parts[part]
    f = np.asarray(faces, dtype=np.int64).copy()
    vid = np.unique(f[p.faces])
    moved = rotate_about_hinge(np.asarray(vertices)[vid], p.hinge.origin, p.hinge.direction, angle)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[vid] = len(vertices) + np.arange(len(vid))
    f[p.faces] = remap[f[p.faces]]
    return np.concatenate([np.asarray(vertices, dtype=np.float64), moved]), f


@dataclass
class PersonLabel:
    """A person added to an edited scene, in the image's pixels (see :func:`add_people`).

    Attributes:
        car_index: index of the car interacted with (``Scene.cars``); part: its opened part;
        label: the interaction (``get_in`` ...).
        mask: (H, W) bool visible person pixels; object_mask: visible luggage pixels.
        bbox: COCO ``[x, y, w, h]`` of ``mask``; area: its pixel count.
        keypoints: (17, 3) float32 COCO ``[x, y, v]`` (2 visible, 1 hidden by a car, 0 outside the image).
    """

    car_index: int
    part: str
    label: str
    mask: np.ndarray
    object_mask: np.ndarray
    bbox: list[float]
    keypoints: np.ndarray
    area: int


def add_people(
    image: np.ndarray,
    state,
    K: np.ndarray,
    cars: list,
    candidates: list[tuple[int, str, float]],
    p_human: float,
    rng: np.random.Generator,
    env: EnvMap | None,
    max_people: int = 2,
    stats=None,
    config: HumanConfig | None = None,
) -> list[PersonLabel]:
    """Add people interacting with opened parts of an edited scene (the VUS edit's ``p_human`` step).

    Args:
        image: (H, W, 3) uint8, modified in place.
        state: the scene's final fragments (``augment.raster.Raster``: ``depth``, ``mesh_id`` = car index),
            modified in place: person pixels get the person's depth and ``mesh_id`` -1, so the cars'
            instance masks built from it lose what the person hides.
        K: intrinsics. cars: ``Scene.cars`` (``vertices``, ``faces``, ``pose``, ``parts``, ``model``).
        candidates: ``(car index, movable part, angle in radians)`` of every opened part.
        p_human: probability that a car with an opened door/trunk/bonnet gets a person (one per car).
        env: the edit's environment map (None: a default sky).
        stats: a Counter to add ``people`` and ``people_failed`` (no valid placement) to.
    """
    from augment.camera import pose_to_rt
    from augment.human.placement import PlacementError

    by_car: dict[int, list[tuple[str, float]]] = {}
    for i, part, angle in candidates:
        if motions_for(part) and cars[i].parts is not None and part in cars[i].parts.parts:
            by_car.setdefault(int(i), []).append((part, float(angle)))
    if not by_car or p_human <= 0:
        return []
    cfg = config or HumanConfig()
    body = load_body_model(cfg.asset)
    order = sorted(by_car)
    draws = rng.random(len(order))  # one draw per candidate car, in car order: reproducible
    chosen = [i for i, d in zip(order, draws, strict=True) if d < p_human]
    if len(chosen) > max_people:
        chosen = sorted(rng.choice(chosen, size=max_people, replace=False).tolist())
    people = []
    for i in chosen:
        car = cars[i]
        part, angle = by_car[i][int(rng.integers(len(by_car[i])))]
        R, t = pose_to_rt(car.pose)
        vehicle = VehicleInScene(
            car.model or f"car{i}",
            np.asarray(car.vertices, dtype=np.float64),
            np.asarray(car.faces, dtype=np.int64),
            R,
            t,
            car.parts,
            annotation_id=i,
        )
        try:
            res = add_human(
                image, state.depth, K, vehicle, part, angle, env, rng, cfg, body=body, inplace=True
            )  # the person, the case and the contact shadow; their depth
        except PlacementError:
            if stats is not None:
                stats["people_failed"] += 1
            continue
        state.mesh_id[res.person_mask | res.object_mask] = -1
        people.append(
            PersonLabel(
                car_index=i,
                part=part,
                label=res.interaction["label"],
                mask=res.person_mask,
                object_mask=res.object_mask,
                bbox=res.bbox,
                keypoints=res.keypoints.astype(np.float32),
                area=int(res.person_mask.sum()),
            )
        )
        if stats is not None:
            stats["people"] += 1
    # A later person may hide an earlier one: keep each mask to the pixels it still owns.
    for k, p in enumerate(people):
        for q in people[k + 1 :]:
            p.mask &= ~(q.mask | q.object_mask)
        p.area = int(p.mask.sum())
        p.bbox = mask_bbox(p.mask)
    return people
