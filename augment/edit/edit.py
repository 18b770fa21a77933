"""``edit_scene``: one VUS edit of a source scene, per sample, as the DataLoader workers call it.

Pipeline per image (stage names are those of the timings and of ``vusnet-bench augment``):

1. ``render``: full-scene z-buffer of every car (occlusion + labels), then per edited car its opened
   re-render in a crop.
2. ``warp`` / ``fill``: the opened part's front side coloured by ``forward_knn`` (eqs. 1-4 + bilateral) or
   ``inverse`` (``augment.edit.movable``).
3. ``invisible``: reverse side (BRDF under the image's environment map) and revealed interior
   (``augment.edit.invisible``), then depth-tested compositing (``augment.edit.composite``).
4. ``lights``: lamps switched on, their emission added with a bloom (``augment.edit.lights``).
5. ``human`` (only with ``EditConfig.p_human > 0`` or ``p_bystander > 0``): people interacting with opened
   doors, trunks and bonnets, and bystanders beside cars without interacting (VHI data,
   ``augment.human.synth.add_people``), depth-tested against the edited scene.
6. ``labels``: instance/part masks, boxes, categories, state vectors from the final scene state (a
   person hides the car pixels behind it).

Cars are edited far to near, each against the running scene state, so several edits in one image
composite correctly with each other.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np

from augment.camera import pose_to_rt
from augment.edit.composite import composite_layer
from augment.edit.grain import Grain, add_grain, estimate_grain
from augment.edit.invisible import estimate_env_map, fill_interior, interior_patch, material_for, shade_reverse_side
from augment.edit.labels import CarLabel, build_labels, pixels_by_car
from augment.edit.lights import lamp_colours, light_lamp
from augment.edit.movable import relight_moved, render_opened, warp_forward_knn, warp_inverse
from augment.edit.sampler import CarEdit, CarStats, EditConfig, plan_edits
from augment.edit.scene import PART_INDEX, RasterPool, Scene, model_data, posed_vertices, projected_crop, render_scene
from augment.raster import DEFAULT_NEAR, Raster, rasterize
from augment.shading import EnvMap
from augment.vocab import PART_NAMES, PART_OPEN_STATE

STAGES = ("render", "warp", "fill", "invisible", "lights", "human", "labels")
#: What each pixel an edit wrote shows (``edit_scene(record_regions=True)``): the moved part's outer side
#: (warped, relit), its reverse side (shaded), the revealed body opening (interior), a switched lamp.
REGIONS = ("outer_side", "reverse_side", "opening", "lamps")

_POOL = RasterPool()


@dataclass
class EditResult:
    """Output of :func:`edit_scene`.

    Attributes:
        image: (H, W, 3) uint8 RGB edited image (a new array; the scene's image is untouched).
        labels: one :class:`~augment.edit.labels.CarLabel` per visible car.
        edits: the edits applied (car index, motions, light items).
        stats: Counter of skip reasons (``augment.edit.sampler.SKIP_REASONS``) and ``edited``.
        timings: stage -> milliseconds summed over the image (``STAGES``).
        env_map: the environment map estimated from the image, if one was needed.
        people: ``augment.human.synth.PersonLabel`` per person added (``EditConfig.p_human``), then per
            bystander (``EditConfig.p_bystander``; ``PersonLabel.bystander``).
        regions: with ``record_regions=True``, (H, W) bool per :data:`REGIONS` name: the pixels the edit
            wrote as that region (in the final image); otherwise None.
    """

    image: np.ndarray
    labels: list[CarLabel]
    edits: list[CarEdit]
    stats: Counter
    timings: dict[str, float] = field(default_factory=dict)
    env_map: EnvMap | None = None
    people: list = field(default_factory=list)
    regions: dict[str, np.ndarray] | None = None


def _tick(timings: dict, stage: str, t0: float) -> float:
    t = time.perf_counter()
    timings[stage] = timings.get(stage, 0.0) + (t - t0) * 1e3
    return t


def _own_pixels(car, K: np.ndarray, height: int, width: int, P: np.ndarray | None = None, crop=None) -> int:
    """Pixels the car covers when rendered alone (inside the image), in its projected window (``P``: its
    posed vertices, ``crop``: that window, when the caller has them)."""
    P = posed_vertices(car) if P is None else P
    crop = projected_crop(P, K, height, width) if crop is None else crop
    if crop.empty():
        return 0
    r = rasterize(P, model_data(car).faces, crop.shift_K(K), crop.height, crop.width)
    return int((r.face_id >= 0).sum())


def _windows_alone(windows: list) -> list[bool]:
    """For each car's projected window (a ``Crop``, or None for a car that draws nothing), whether no other
    car's window meets it: then no other car can hide any of its pixels."""
    alone = []
    for i, a in enumerate(windows):
        alone.append(
            a is not None
            and not any(
                b is not None and j != i and a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1
                for j, b in enumerate(windows)
            )
        )
    return alone


def own_pixels_bound(u: np.ndarray, v: np.ndarray, height: int, width: int) -> float:
    """An upper bound of the pixels a mesh whose vertices project to ``(u, v)`` (pixels) covers inside the
    image: its triangles lie in the convex hull of the projected vertices; clipped to the image's pixel
    centres that hull has area A and perimeter P, and a convex region holds at most A + P/2 + 1 lattice
    points (Nosarzewska); A + P + 1 leaves half a pixel around the hull for rounding."""
    pts = np.stack([u, v], axis=1).astype(np.float32)
    hull = cv2.convexHull(pts)
    frame = np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]], dtype=np.float32)
    area, clipped = cv2.intersectConvexConvex(hull, frame)
    if clipped is None or area <= 0:
        return float(cv2.contourArea(hull) + cv2.arcLength(hull, True) + 1.0)
    return float(area + cv2.arcLength(clipped, True) + 1.0)


def car_stats(
    scene: Scene, state: Raster, own_pixels_min: float | None = None, visible_fraction: float | None = None
) -> list[CarStats]:
    """Visibility, truncation and visible part pixels of every car, from the full-scene raster.

    ``own_pixels_min``: cars in front of the camera with at least this many visible pixels are also
    rendered alone, for ``CarStats.own_pixels`` (the occlusion filter ``min_visible_fraction``); the others
    keep ``own_pixels = 0`` (unknown). None: no car is. A car is not rendered again, and gets its visible
    pixels as its own, when nothing can hide it (its projected window meets no other car's) or when its
    visible pixels are already at least ``visible_fraction`` (the filter's ``min_visible_fraction``, in
    (0, 1]) of an upper bound of its own pixels (:func:`own_pixels_bound`): the filter passes it either way.
    """
    H, W = scene.size
    pix, starts = pixels_by_car(state.mesh_id, len(scene.cars))
    counts = np.diff(starts)
    face_flat = state.face_id.ravel()
    posed = [posed_vertices(car) for car in scene.cars]
    # Projected windows (a car crossing the camera plane may cover anything; one behind it, nothing).
    windows = []
    for P in posed:
        front = P[:, 2] >= DEFAULT_NEAR
        windows.append(None if not front.any() else projected_crop(P, scene.K, H, W))
    alone = _windows_alone(windows)
    out = []
    for i, car in enumerate(scene.cars):
        data = model_data(car)
        P = posed[i]
        z = P[:, 2]
        behind = bool((z < DEFAULT_NEAR).all())
        if behind:
            trunc = 1.0
        elif (z < DEFAULT_NEAR).any():
            trunc = 1.0  # crosses the camera plane: never edited
        else:
            p = P @ scene.K.T
            u, v = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
            box = max(u.max() - u.min(), 1e-9) * max(v.max() - v.min(), 1e-9)
            inside = max(0.0, min(u.max(), W) - max(u.min(), 0.0)) * max(0.0, min(v.max(), H) - max(v.min(), 0.0))
            trunc = float(1.0 - inside / box)
        fids = face_flat[pix[starts[i] : starts[i + 1]]]
        part_pixels = {}
        if car.parts is not None and fids.size:
            hist = np.bincount(data.face_part[fids] + 1, minlength=len(PART_NAMES) + 1)
            part_pixels = {name: int(hist[PART_INDEX[name] + 1]) for name in car.parts.parts}
        ign = 0.0
        if scene.ignore_mask is not None and counts[i]:
            ign = float(scene.ignore_mask.ravel()[pix[starts[i] : starts[i + 1]]].mean())
        own_px = 0
        if own_pixels_min is not None and car.parts is not None and trunc < 1.0 and counts[i] >= own_pixels_min:
            passes = (
                visible_fraction is not None
                and 0.0 < visible_fraction <= 1.0
                and counts[i] >= visible_fraction * own_pixels_bound(u, v, H, W)
            )
            own_px = int(counts[i]) if alone[i] or passes else _own_pixels(car, scene.K, H, W, P, windows[i])
        out.append(
            CarStats(
                visible_pixels=int(counts[i]),
                own_pixels=own_px,
                truncation=trunc,
                behind_camera=behind,
                part_pixels=part_pixels,
                ignore_fraction=ign,
            )
        )
    return out


def _face_part_map(owner: np.ndarray, face_id: np.ndarray, face_part: np.ndarray) -> np.ndarray:
    """(h, w) int16 part index of the car's own pixels (-1 body), -2 elsewhere. Face ids of other cars
    index other models, so only the car's own pixels are looked up."""
    out = np.full(face_id.shape, -2, dtype=np.int16)
    sel = owner & (face_id >= 0)
    out[sel] = face_part[face_id[sel]]
    return out


def _paint_colour(image_crop: np.ndarray, mask: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    pix = image_crop[mask]
    if pix.shape[0] < 8:
        return fallback
    if pix.shape[0] > 4096:
        pix = pix[:: pix.shape[0] // 4096]
    return np.median(pix, axis=0).astype(np.float32)


def apply_car_edit(
    image: np.ndarray,
    state: Raster,
    scene: Scene,
    edit: CarEdit,
    config: EditConfig,
    rng: np.random.Generator,
    env: EnvMap | None,
    timings: dict,
    pool: RasterPool | None = None,
    regions: dict[str, np.ndarray] | None = None,
    grain: tuple[Grain, np.random.Generator] | None = None,
) -> dict | None:
    """Apply one car's edit in place (image and scene state). Returns the label info for
    :func:`~augment.edit.labels.build_labels` or None when nothing of the car could be edited.
    ``regions``: (H, W) bool masks per :data:`REGIONS` name, updated with the pixels written.
    ``grain``: the source image's noise and the generator of its draws, topped up in the outer side,
    reverse side and opening (``augment.edit.grain``; None: the synthesised pixels stay as smooth as they
    come)."""
    H, W = scene.size
    i = edit.car_index
    car = scene.cars[i]
    data = model_data(car)
    items: list[str] = []
    parts: list[str] = []
    part_mask = None
    t = time.perf_counter()
    if edit.motions:
        opened = render_opened(car, edit.motions, scene.K, H, W, pool)
        t = _tick(timings, "render", t)
        if opened is not None:
            crop, sl = opened.crop, opened.crop.slices
            r = opened.raster
            cov = r.face_id >= 0
            front = opened.moved & ~r.backface
            reverse = opened.moved & r.backface
            if config.warp == "inverse":
                rgb_front = warp_inverse(image, state, i, car, opened, front, timings=timings)
            else:
                rgb_front = warp_forward_knn(
                    image, state, i, car, opened, front, bilateral=config.bilateral, timings=timings
                )
            t = time.perf_counter()
            owner_c = state.mesh_id[sl] == i
            fid_c = state.face_id[sl]
            closed_fp = _face_part_map(owner_c, fid_c, data.face_part)
            moved_ids = np.array([PART_INDEX[m.part] for m in edit.motions], dtype=np.int16)
            closed_moved = np.isin(closed_fp, moved_ids)
            # Where a moved part was: the body opening shows (interior), or nothing of the mesh does
            # (rays through both openings of a shell model): also interior, it is inside the car.
            uncovered = closed_moved & ~cov
            revealed = cov & ~opened.moved & closed_moved
            img_crop = image[sl]
            layer = img_crop.astype(np.float32)
            layer[front] = rgb_front[front]
            if config.relight and env is not None and front.any():
                fr, fc = np.nonzero(front)
                layer[fr, fc] = relight_moved(rgb_front[fr, fc], fr, fc, car, opened, env)
            fallback = _paint_colour(img_crop, owner_c, np.full(3, 128.0, np.float32))
            if reverse.any():
                rr, cc = np.nonzero(reverse)
                fid = r.face_id[rr, cc]
                b = r.bary[rr, cc].astype(np.float64)
                tri = data.faces[fid]
                Vo = opened.vertices_open
                P = Vo[tri[:, 0]] * b[:, 0:1] + Vo[tri[:, 1]] * b[:, 1:2] + Vo[tri[:, 2]] * b[:, 2:3]
                n = np.cross(Vo[tri[:, 1]] - Vo[tri[:, 0]], Vo[tri[:, 2]] - Vo[tri[:, 0]])
                n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
                fp = opened.face_part[rr, cc]
                for m in edit.motions:
                    sel = fp == PART_INDEX[m.part]
                    if not sel.any():
                        continue
                    paint = _paint_colour(img_crop, closed_fp == PART_INDEX[m.part], fallback)
                    layer[rr[sel], cc[sel]] = shade_reverse_side(
                        P[sel], n[sel], material_for(m.part), paint, env if config.envmap == "image" else None
                    )
            interior = revealed | uncovered
            if interior.any():
                ir, ic = np.nonzero(interior)
                if config.interior == "patch":
                    layer[ir, ic] = interior_patch(image, ir + crop.y0, ic + crop.x0, rng)
                else:
                    layer[ir, ic] = fill_interior(ir.size, config.interior, rng, gray=config.gray)
            if grain is not None:
                for written in (front, reverse, interior):
                    add_grain(layer, written, *grain)
            layer_mask = cov | uncovered
            layer_depth = np.where(cov, r.depth, state.depth[sl]).astype(np.float32)
            layer_face = np.where(cov, r.face_id, -1).astype(np.int32)
            won = composite_layer(image, state, i, crop, layer, layer_mask, layer_depth, layer_face, r.backface)
            part_mask = np.zeros((H, W), dtype=bool)
            part_mask[sl] = won & opened.moved
            if regions is not None:
                for mask in regions.values():  # a nearer car's edit overwrites a farther one's pixels
                    mask[sl] &= ~won
                for name, written in (("outer_side", front), ("reverse_side", reverse), ("opening", interior)):
                    regions[name][sl] |= won & written
            for m in edit.motions:
                items.append(PART_OPEN_STATE[m.part])
                parts.append(m.part)
            t = _tick(timings, "invisible", t)
    if edit.light_items:
        colours = lamp_colours(edit.light_items)
        emission = edit.lamp_emission if edit.lamp_emission is not None else float(np.mean(config.lamp_emission))
        P = posed_vertices(car)
        crop = projected_crop(P, scene.K, H, W, margin=48)
        lit_any = False
        if not crop.empty():
            sl = crop.slices
            owner_c = state.mesh_id[sl] == i
            fid_c = state.face_id[sl]
            fp = _face_part_map(owner_c, fid_c, data.face_part)
            # A lamp shines outwards: its back faces (the lamp seen from inside, through an opening) stay dark.
            fp[state.backface[sl]] = -2
            depth_c = state.depth[sl]
            img_crop = image[sl]
            for lamp, colour in colours.items():
                rr, cc = np.nonzero(fp == PART_INDEX[lamp])
                if rr.size == 0:
                    continue
                z_lamp = float(np.median(depth_c[rr, cc]))
                other = (state.mesh_id[sl] >= 0) & ~owner_c & (depth_c < z_lamp)
                light_lamp(img_crop, rr, cc, colour, emission, glow_mask=~other, image_width=W)
                if regions is not None:
                    regions["lamps"][sl][rr, cc] = True
                if part_mask is None:
                    part_mask = np.zeros((H, W), dtype=bool)
                part_mask[sl][rr, cc] = True
                parts.append(lamp)
                lit_any = True
        if lit_any:
            items.extend(edit.light_items)
        t = _tick(timings, "lights", t)
    if not items:
        return None
    return {"states": items, "parts": parts, "part_mask": part_mask}


def edit_scene(
    scene: Scene,
    rng: np.random.Generator,
    config: EditConfig | None = None,
    edits: list[CarEdit] | None = None,
    pool: RasterPool | None = _POOL,
    record_regions: bool = False,
) -> EditResult:
    """Edit a scene: draw edits with the sampler (or apply ``edits`` as given) and label the result.

    Args:
        scene: the source; its image is not modified.
        rng: the only source of randomness (same seed -> same result).
        config: editing settings (defaults: ``EditConfig()``).
        edits: explicit edits (skips the sampler; used by tests, previews and benchmarks).
        pool: raster buffer pool (one per worker process by default).
        record_regions: also return which pixels the edit wrote as which region (``EditResult.regions``;
            for the fidelity benchmark).
    """
    config = config or EditConfig()
    timings = {s: 0.0 for s in STAGES}
    t = time.perf_counter()
    state = render_scene(scene, pool=pool)  # labels copy what they need: the state can be pooled
    t = _tick(timings, "render", t)
    stats_t = time.perf_counter()
    if edits is None:
        own_min = config.min_area * config.pixel_scale(scene.size[1]) if config.min_visible_fraction > 0 else None
        stats = car_stats(scene, state, own_pixels_min=own_min, visible_fraction=config.min_visible_fraction)
        edits, reasons = plan_edits(scene, stats, config, rng)
    else:
        reasons = Counter(edited=len(edits))
    timings["labels"] += (time.perf_counter() - stats_t) * 1e3
    image = scene.image.copy()
    env = None
    if any(e.motions for e in edits) and config.envmap == "image":
        t = time.perf_counter()
        env = estimate_env_map(scene.image)
        _tick(timings, "invisible", t)
    grain = None
    if config.grain and any(e.motions for e in edits):
        t = time.perf_counter()
        # a stream of its own: every other draw of the edit (interiors, people) is the same with grain or without
        grain = estimate_grain(scene.image), rng.spawn(1)[0]
        _tick(timings, "invisible", t)
    # Far to near: a nearer edited car is composited over a farther one.
    order = sorted(edits, key=lambda e: -float(pose_to_rt(scene.cars[e.car_index].pose)[1][2]))
    info: dict[int, dict] = {}
    applied = []
    regions = {name: np.zeros(scene.size, dtype=bool) for name in REGIONS} if record_regions else None
    for e in order:
        res = apply_car_edit(image, state, scene, e, config, rng, env, timings, pool, regions, grain)
        if res is not None:
            info[e.car_index] = res
            applied.append(e)
    people = []
    if (config.p_human > 0 and applied) or config.p_bystander > 0:
        from augment.human.synth import add_people

        t = time.perf_counter()
        if env is None and config.envmap == "image" and config.p_bystander > 0:
            env = estimate_env_map(scene.image)  # bystanders are lit as the scene, edited cars or not
        opened = [
            (e.car_index, m.part, m.angle) for e in applied for m in e.motions if m.part in info[e.car_index]["parts"]
        ]  # parts that were really opened in the image
        people = add_people(
            image,
            state,
            scene.K,
            scene.cars,
            opened,
            config.p_human,
            rng,
            env,
            max_people=config.max_humans,
            stats=reasons,
            p_bystander=config.p_bystander,
            max_bystanders=config.max_bystanders,
        )
        _tick(timings, "human", t)
    t = time.perf_counter()
    labels = build_labels(state, scene.cars, info, scene.ignore_mask)
    _tick(timings, "labels", t)
    reasons["edited"] = len(applied)
    return EditResult(
        image=image,
        labels=labels,
        edits=applied,
        stats=reasons,
        timings=timings,
        env_map=env,
        people=people,
        regions=regions,
    )
