"""VHI data synthesis: add one articulated, textured human interacting with an opened part of a car, or a
bystander standing or walking beside a car without interacting with it.

Entry points :func:`add_human`, :func:`add_bystander` and, for an edited scene, :func:`add_people`. The
car is given in its model frame with its pose (``R_g``, ``t_g`` of ``augment.camera.pose_to_rt``) and its
part annotation; the part must already be opened by ``angle`` in
the image (the VUS edit did that) and in ``depth`` (the scene's depth buffer, every car rasterised, the
opened part included). Steps (per-stage times in ``HumanResult.timings``, milliseconds):

``pose``     motion frame, body shape, coarse placement, arm IK, car-collision rejection (placement.py)
``texture``  a procedural texture from the database (texture.py)
``raster`` / ``shade`` / ``shadow``  rendering and compositing (render.py)
``labels``   mask, box, keypoints with visibility, updated car mask, interaction record

A bystander (:func:`add_bystander`) shares every stage but the pose: it stands or walks
(``augment.human.motion.BYSTANDER_MOTIONS``) on the ground beside a car, clear of every car near it and
of the opened parts (``augment.human.placement.place_bystander``), and has no interaction record: next to a
car is not interacting with it.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from augment.camera import rotate_about_hinge
from augment.human.body import BodyModel, load_body_model
from augment.human.motion import BYSTANDER_MOTIONS, MOTION_PARTS, sample_motion
from augment.human.placement import (
    CarCollider,
    CarSolid,
    Placement,
    PlacementConfig,
    SceneCollider,
    place_body,
    place_bystander,
)
from augment.human.render import hide_behind_object, keypoint_labels, mask_bbox, render_human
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
        opened: movable part -> angle (radians) it is opened by in the image (the bystanders' collision
            test and clearance; :func:`add_human` takes its part and angle as arguments).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    R_g: np.ndarray
    t_g: np.ndarray
    parts: PartAnnotation
    annotation_id: int | None = None
    opened: dict[str, float] = field(default_factory=dict)


@dataclass
class HumanConfig:
    """Parameters of :func:`add_human`."""

    placement: PlacementConfig = field(default_factory=PlacementConfig)
    texture_size: int = 256
    shadow_strength: float = 0.55
    luggage_colours: tuple = ((0.05, 0.05, 0.06), (0.35, 0.05, 0.05), (0.10, 0.15, 0.35), (0.45, 0.45, 0.47))
    asset: str | None = None  # body asset path (None: the default cache)
    bystander_depth: tuple[float, float] = (2.0, 40.0)  # a bystander's car lies this far ahead (camera z, m)
    bystander_near: float = 0.5  # every bystander vertex this far ahead of the camera at least (m)


@dataclass
class HumanResult:
    """One synthesised human.

    Attributes:
        image: (H, W, 3) uint8 with the person (and case) drawn in.
        depth: (H, W) float32 scene depth including the person (for adding more people).
        person_mask: (H, W) bool visible person pixels. object_mask: visible luggage pixels.
        bbox: COCO ``[x, y, w, h]`` of the visible person.
        keypoints: (17, 3) COCO ``[x, y, v]`` (v: 2 visible, 1 occluded by the scene or the carried case,
            0 outside).
        interaction: ``{"vehicle": annotation id, "part": part, "label": motion}`` (DESIGN.md); None for a
            bystander.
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
    interaction: dict | None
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


def scene_colliders(car: VehicleInScene, others: list[VehicleInScene]) -> list[SceneCollider]:
    """Colliders of ``others`` (``car`` among them when it is to be tested too) in ``car``'s model frame
    (``augment.human.placement.SceneCollider``): each opened part of a car, or its closed solid when
    none is opened. A point ``p`` of ``car``'s model frame lies at ``R_o^T (R p + t - t_o)`` in car o's."""
    out = []
    R, t = np.asarray(car.R_g, dtype=np.float64), np.asarray(car.t_g, dtype=np.float64)
    for o in others:
        Ro, to = np.asarray(o.R_g, dtype=np.float64), np.asarray(o.t_g, dtype=np.float64)
        R_rel, t_rel = Ro.T @ R, Ro.T @ (t - to)
        opened = [(p, a) for p, a in sorted(o.opened.items()) if o.parts is not None and p in o.parts.parts]
        if opened:
            out += [(R_rel, t_rel, car_collider(o, p), float(a)) for p, a in opened]
        else:
            out.append((R_rel, t_rel, CarCollider(o.vertices, o.faces, solid=car_solid(o)), 0.0))
    return out


def opened_part_points(car: VehicleInScene, stride: int = 4) -> np.ndarray:
    """(N, 3) every ``stride``-th vertex of ``car``'s opened parts at their angles (camera frame, metres)."""
    pts = []
    for part, angle in sorted(car.opened.items()):
        p = car.parts.parts.get(part) if car.parts is not None else None
        hinge = p.hinge if p is not None else None
        if p is None or hinge is None:
            continue
        vid = np.unique(np.asarray(car.faces)[p.faces])[::stride]
        moved = rotate_about_hinge(np.asarray(car.vertices)[vid], hinge.origin, hinge.direction, angle)
        pts.append(moved @ np.asarray(car.R_g).T + car.t_g)
    return np.concatenate(pts) if pts else np.zeros((0, 3))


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
    timings["pose"] = (time.perf_counter() - t0) * 1e3
    interaction = {"vehicle": car.annotation_id, "part": part, "label": motion}
    return _draw_placed(
        image, depth, K, car, placement, interaction, env, rng, cfg, body, car_mask, inplace, timings, t0
    )


def add_bystander(
    image: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    car: VehicleInScene,
    env: EnvMap | None,
    rng: np.random.Generator,
    config: HumanConfig | None = None,
    nearby: list[VehicleInScene] | None = None,
    avoid: np.ndarray | None = None,
    motion: str | None = None,
    car_mask: np.ndarray | None = None,
    body: BodyModel | None = None,
    inplace: bool = False,
) -> HumanResult:
    """Add a bystander: a person standing or walking on the ground beside ``car`` without interacting with
    it (no interaction record), facing a random direction, clear of the opened parts of the cars near it.

    Args:
        image, depth, K, env, rng, car_mask, body, inplace: as for :func:`add_human`; ``car.opened`` names
            the parts opened in the image.
        nearby: the scene's cars the body must not penetrate (``car`` included; their ``opened`` parts at
            their angles); None: ``[car]``.
        avoid: (M, 3) camera-frame points the feet keep ``config.placement.bystander_clearance`` from on
            the ground (other people), in addition to the opened parts of ``nearby``.
        motion: a ``BYSTANDER_MOTIONS`` pose (``stand``, ``walk``); None draws one.
    Raises:
        augment.human.placement.PlacementError: no placement passed the clearance, view and collision tests.
    """
    cfg = config or HumanConfig()
    body = body or load_body_model(cfg.asset)
    if not _has_frame(car.parts):
        raise ValueError(f"car {car.name!r}: a bystander needs the part annotation's frame (front, left, up)")
    options = sorted(BYSTANDER_MOTIONS)
    if motion is None:
        motion = options[int(rng.integers(len(options)))]
    elif motion not in options:
        raise ValueError(f"bystander motion {motion!r}: expected one of {options}")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    R, t = np.asarray(car.R_g, dtype=np.float64), np.asarray(car.t_g, dtype=np.float64)
    H, W = depth.shape
    avoid_cam = np.concatenate([opened_part_points(c) for c in (nearby or [car])] + [np.zeros((0, 3))])
    if avoid is not None:
        avoid_cam = np.concatenate([avoid_cam, np.asarray(avoid, dtype=np.float64).reshape(-1, 3)])

    def in_view(vertices: np.ndarray) -> bool:
        # In front of the camera, and the body's centre projects into the image.
        cam = vertices @ R.T + t
        if cam[:, 2].min() < cfg.bystander_near:
            return False
        u, v, w = K @ cam.mean(0)
        return 0.0 <= u / w < W and 0.0 <= v / w < H

    placement = place_bystander(
        body,
        lambda r: sample_motion(motion, r, body.num_shape),
        car.vertices,
        car.parts.frame,
        rng,
        scene_colliders(car, nearby or [car]),
        (avoid_cam - t) @ R,  # camera -> car model frame
        in_view,
        cfg.placement,
    )
    timings["pose"] = (time.perf_counter() - t0) * 1e3
    return _draw_placed(image, depth, K, car, placement, None, env, rng, cfg, body, car_mask, inplace, timings, t0)


def _draw_placed(
    image: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    car: VehicleInScene,
    placement: Placement,
    interaction: dict | None,
    env: EnvMap | None,
    rng: np.random.Generator,
    cfg: HumanConfig,
    body: BodyModel,
    car_mask: np.ndarray | None,
    inplace: bool,
    timings: dict[str, float],
    t0: float,
) -> HumanResult:
    """Texture, render and label a body placed in ``car``'s model frame (the stages after ``pose``)."""
    t1 = time.perf_counter()
    texture, _ = sample_texture(body, rng, cfg.texture_size)
    lug_alb = np.asarray(cfg.luggage_colours[int(rng.integers(len(cfg.luggage_colours)))], dtype=np.float64)
    t2 = time.perf_counter()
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
    kp_cam = placement.body.keypoints @ R.T + t
    kp = keypoint_labels(kp_cam, K, depth)  # against the scene without the person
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
    if luggage is not None:
        kp = hide_behind_object(kp, kp_cam, K, rendered.object_mask, rendered.depth)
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
        interaction=interaction,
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
        car_index: index of the car interacted with (``Scene.cars``), or for a bystander the car it stands
            beside; part: the opened part interacted with; label: the interaction (``get_in`` ...); both
            None for a bystander (:attr:`bystander`), which has no interaction record.
        mask: (H, W) bool visible person pixels; object_mask: visible luggage pixels.
        bbox: COCO ``[x, y, w, h]`` of ``mask``; area: its pixel count.
        keypoints: (17, 3) float32 COCO ``[x, y, v]`` (2 visible, 1 hidden by a car or the carried case, 0
            outside the image).
    """

    car_index: int
    part: str | None
    label: str | None
    mask: np.ndarray
    object_mask: np.ndarray
    bbox: list[float]
    keypoints: np.ndarray
    area: int

    @property
    def bystander(self) -> bool:
        """Next to a car without interacting with it (no interaction record)."""
        return self.label is None


def scene_vehicle(cars: list, i: int, opened: dict[str, float]) -> VehicleInScene:
    """Scene car ``i`` (``Scene.cars``: ``vertices``, ``faces``, ``pose``, ``parts``, ``model``) as a
    :class:`VehicleInScene` with its opened parts."""
    from augment.camera import pose_to_rt

    car = cars[i]
    R, t = pose_to_rt(car.pose)
    return VehicleInScene(
        car.model or f"car{i}",
        np.asarray(car.vertices, dtype=np.float64),
        np.asarray(car.faces, dtype=np.int64),
        R,
        t,
        car.parts,
        annotation_id=i,
        opened=dict(opened),
    )


def _person_label(i: int, res: HumanResult) -> PersonLabel:
    inter = res.interaction or {}
    return PersonLabel(
        car_index=i,
        part=inter.get("part"),
        label=inter.get("label"),
        mask=res.person_mask,
        object_mask=res.object_mask,
        bbox=res.bbox,
        keypoints=res.keypoints.astype(np.float32),
        area=int(res.person_mask.sum()),
    )


def _ground_point(res: HumanResult, car: VehicleInScene) -> np.ndarray:
    """(3,) camera-frame point on the ground under a placed person (its body origin)."""
    return np.asarray(car.R_g) @ res.placement.body_to_model[1] + np.asarray(car.t_g)


def _has_frame(parts: PartAnnotation | None) -> bool:
    """The part annotation gives the car's frame (front, left, up): a bystander can be placed beside it."""
    return parts is not None and {"front", "left", "up"} <= set(parts.frame)


def bystander_anchors(cars: list, K: np.ndarray, size: tuple[int, int], config: HumanConfig) -> list[int]:
    """Indices of the scene cars a bystander may stand beside: with a part annotation frame, their origin
    ``config.bystander_depth`` ahead of the camera and projecting into the ``(H, W)`` image."""
    from augment.camera import pose_to_rt

    H, W = size
    lo, hi = config.bystander_depth
    out = []
    for i, car in enumerate(cars):
        if not _has_frame(car.parts):
            continue
        _, t = pose_to_rt(car.pose)
        if not lo <= t[2] <= hi:
            continue
        u, v, w = np.asarray(K) @ t
        if 0.0 <= u / w < W and 0.0 <= v / w < H:
            out.append(i)
    return out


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
    p_bystander: float = 0.0,
    max_bystanders: int = 0,
) -> list[PersonLabel]:
    """Add people interacting with opened parts of an edited scene (the VUS edit's ``p_human`` step), then
    bystanders beside its cars (``p_bystander``).

    Args:
        image: (H, W, 3) uint8, modified in place.
        state: the scene's final fragments (``augment.raster.Raster``: ``depth``, ``mesh_id`` = car index),
            modified in place: person pixels get the person's depth and ``mesh_id`` -1, so the cars'
            instance masks built from it lose what the person hides.
        K: intrinsics. cars: ``Scene.cars`` (``vertices``, ``faces``, ``pose``, ``parts``, ``model``).
        candidates: ``(car index, movable part, angle in radians)`` of every opened part.
        p_human: probability that a car with an opened door/trunk/bonnet gets a person (one per car).
        env: the edit's environment map (None: a default sky).
        stats: a Counter to add ``people``, ``people_failed`` (no valid placement), ``bystanders`` and
            ``bystanders_failed`` to.
        p_bystander: probability that the image gets bystanders: then 1..``max_bystanders`` (uniform) of
            them, each beside a different car of :func:`bystander_anchors` (drawn uniformly, closed or
            opened: a bystander keeps clear of opened parts), after the interacting people and clear of
            them. 0 draws nothing: the result and the rng's state are those without bystanders.
    Returns:
        the interacting people (in car order), then the bystanders (``PersonLabel.bystander``).
    """

    opened: dict[int, dict[str, float]] = {}
    by_car: dict[int, list[tuple[str, float]]] = {}
    for i, part, angle in candidates:
        opened.setdefault(int(i), {})[part] = float(angle)
        if motions_for(part) and cars[i].parts is not None and part in cars[i].parts.parts:
            by_car.setdefault(int(i), []).append((part, float(angle)))
    want_people = bool(by_car) and p_human > 0
    want_bystanders = p_bystander > 0 and max_bystanders > 0
    if not want_people and not want_bystanders:
        return []
    cfg = config or HumanConfig()
    body = load_body_model(cfg.asset)
    people: list[PersonLabel] = []
    grounds: list[np.ndarray] = []  # camera-frame ground points of the people placed
    for i in _people_cars(by_car, p_human, max_people, rng) if want_people else []:
        part, angle = by_car[i][int(rng.integers(len(by_car[i])))]
        vehicle = scene_vehicle(cars, i, opened.get(i, {}))
        label = _place_person(  # the person, the case and the contact shadow; their depth
            lambda v=vehicle, part=part, angle=angle: add_human(
                image, state.depth, K, v, part, angle, env, rng, cfg, body=body, inplace=True
            ),
            i,
            vehicle,
            state,
            grounds,
            stats,
            "people",
        )
        if label is not None:
            people.append(label)
    if want_bystanders and rng.random() < p_bystander:
        people += _add_bystanders(image, state, K, cars, opened, env, rng, cfg, body, max_bystanders, grounds, stats)
    # A later person may hide an earlier one: keep each mask to the pixels it still owns.
    for k, p in enumerate(people):
        for q in people[k + 1 :]:
            p.mask &= ~(q.mask | q.object_mask)
        p.area = int(p.mask.sum())
        p.bbox = mask_bbox(p.mask)
    return people


def _people_cars(by_car: dict, p_human: float, max_people: int, rng: np.random.Generator) -> list[int]:
    """The cars with an opened part that get an interacting person."""
    order = sorted(by_car)
    draws = rng.random(len(order))  # one draw per candidate car, in car order: reproducible
    chosen = [i for i, d in zip(order, draws, strict=True) if d < p_human]
    if len(chosen) > max_people:
        chosen = sorted(rng.choice(chosen, size=max_people, replace=False).tolist())
    return chosen


def _add_bystanders(
    image, state, K, cars, opened, env, rng, cfg: HumanConfig, body, max_bystanders: int, grounds: list, stats
) -> list[PersonLabel]:
    """1..``max_bystanders`` bystanders beside distinct anchor cars (see :func:`add_people`); ``grounds``
    (camera-frame ground points of the people so far) grows with each one placed."""

    count = int(rng.integers(1, max_bystanders + 1))
    anchors = bystander_anchors(cars, K, state.depth.shape, cfg)
    if not anchors:
        return []
    chosen = sorted(rng.choice(anchors, size=min(count, len(anchors)), replace=False).tolist())
    vehicles = {i: scene_vehicle(cars, i, opened.get(i, {})) for i in range(len(cars))}
    out = []
    for i in chosen:
        car = vehicles[i]
        label = _place_person(
            lambda car=car: add_bystander(
                image,
                state.depth,
                K,
                car,
                env,
                rng,
                cfg,
                nearby=nearby_vehicles(car, list(vehicles.values()), cfg.placement.bystander_gap[1] + 1.0),
                avoid=np.asarray(grounds).reshape(-1, 3),
                body=body,
                inplace=True,
            ),
            i,
            car,
            state,
            grounds,
            stats,
            "bystanders",
        )
        if label is not None:
            out.append(label)
    return out


def _place_person(place, i: int, car: VehicleInScene, state, grounds: list, stats, kind: str) -> PersonLabel | None:
    """Run ``place()`` (:func:`add_human` or :func:`add_bystander`, drawing into the image beside scene car
    ``i``). Placed: the person's pixels leave ``state``'s car ids (later people are not occluded by it as
    by a car), its ground point joins ``grounds``, ``stats[kind]`` counts it and its label is returned.
    No placement passed: ``stats[kind + "_failed"]`` counts it and None is returned."""
    from augment.human.placement import PlacementError

    try:
        res = place()
    except PlacementError:
        if stats is not None:
            stats[f"{kind}_failed"] += 1
        return None
    state.mesh_id[res.person_mask | res.object_mask] = -1
    grounds.append(_ground_point(res, car))
    if stats is not None:
        stats[kind] += 1
    return _person_label(i, res)


def nearby_vehicles(car: VehicleInScene, vehicles: list[VehicleInScene], reach: float) -> list[VehicleInScene]:
    """The ``vehicles`` whose bounding sphere comes within ``reach`` metres of ``car``'s (``car`` first)."""

    def sphere(v: VehicleInScene) -> tuple[np.ndarray, float]:
        c = v.vertices.mean(0)
        return np.asarray(v.R_g) @ c + v.t_g, float(np.linalg.norm(v.vertices - c, axis=1).max())

    (c0, r0) = sphere(car)
    out = [car]
    for v in vehicles:
        if v is car:
            continue
        c, r = sphere(v)
        if np.linalg.norm(c - c0) < r0 + r + reach:
            out.append(v)
    return out
