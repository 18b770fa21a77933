"""What to edit in a scene: which cars, which parts, which angles, which lamps (seeded, counted).

:class:`EditConfig` holds every knob (Hydra's ``conf/augment/*.yaml`` map onto it one to one).
:func:`plan_edits` draws a :class:`CarEdit` per chosen car and counts why the others were skipped.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from augment.edit.invisible import ENVMAP_MODES, INTERIOR_MODES
from augment.edit.lights import LIGHT_EVENTS
from augment.edit.movable import WARPS, PartMotion
from augment.vocab import LIGHT_STATE_PARTS, MOVABLE_PARTS

SKIP_REASONS = (
    "not_sampled",
    "no_parts",
    "behind_camera",
    "too_small",
    "occluded",
    "truncated",
    "ignore",
    "no_visible_part",
    "max_edits",
)


@dataclass
class EditConfig:
    """Settings of VUS editing.

    Attributes:
        p_edit: probability that an eligible car is edited.
        max_edits: at most this many edited cars per image (nearest first is not implied: random).
        parts: movable parts that may be opened.
        max_parts: an edited car opens 1..max_parts movable parts (uniform).
        angle_fraction: (lo, hi) opening angle as a fraction of the part's ``angle_range_deg`` span.
        p_movable: probability that an edited car opens movable parts.
        p_lights: probability that an edited car gets a light event (at least one of the two is done).
        light_events: events to draw from (``augment.edit.lights.LIGHT_EVENTS``).
        lamp_emission: (lo, hi) a light event's lamps emit a radiance drawn uniformly from this range, in
            units of the image's white (``augment.edit.lights.light_lamp``; above 1 the lamp's colour
            channel saturates, as in a photograph).
        min_area: skip cars with fewer visible pixels (at the image's resolution).
        min_visible_rate: skip cars whose dataset visible_rate is lower.
        min_visible_fraction: skip cars of which the scene shows a smaller fraction of their own pixels.
        max_truncation: skip cars with a larger fraction of their projected box outside the image.
        min_part_pixels: a movable part needs this many visible source pixels to be chosen.
        min_lamp_pixels: a light event needs one of its lamps visible with this many pixels.
        pixels_at_width: the image width the three pixel thresholds above are given at; a scene of
            another width scales them by the area ratio (None: thresholds in the scene's own pixels).
        warp: ``inverse`` | ``forward_knn`` (paper); interior: ``gray`` | ``dark`` | ``patch``;
        envmap: ``image`` | ``none``; bilateral: apply the filter after forward_knn; gray: interior level.
        grain: top up the sensor noise of the pixels an edit synthesises (outer side, reverse side,
            opening) to the source image's level (``augment.edit.grain``); False leaves them smooth.
        relight: with ``envmap=image``, relight the moved part's outer side for its new orientation
            (``augment.edit.movable.relight_moved``); False keeps the warped colours as they are.
        p_human: probability that an edited car with an opened door, trunk or bonnet gets a person
            interacting with it (VHI data, ``augment.human``; 0 = VUS only, the body asset is not loaded).
        max_humans: at most this many people per image.
        p_bystander: probability that an image gets bystanders, people standing or walking beside its
            cars (closed or opened, clear of the opened parts) without interacting: person labels with
            keypoints and no interaction record (``augment.human.synth.add_people``; 0 = none).
        max_bystanders: an image with bystanders gets 1..max_bystanders of them (uniform), each beside a
            different car.
    """

    p_edit: float = 0.5
    max_edits: int = 4
    parts: tuple[str, ...] = MOVABLE_PARTS
    max_parts: int = 2
    angle_fraction: tuple[float, float] = (0.35, 1.0)
    p_movable: float = 0.85
    p_lights: float = 0.3
    light_events: tuple[str, ...] = tuple(LIGHT_EVENTS)
    lamp_emission: tuple[float, float] = (1.5, 6.5)
    min_area: int = 1500
    min_visible_rate: float = 0.5
    min_visible_fraction: float = 0.6
    max_truncation: float = 0.25
    min_part_pixels: int = 30
    min_lamp_pixels: int = 4
    pixels_at_width: int | None = None
    warp: str = "inverse"
    interior: str = "gray"
    envmap: str = "image"
    bilateral: bool = True
    gray: int = 72
    relight: bool = True
    grain: bool = True
    p_human: float = 0.0
    max_humans: int = 2
    p_bystander: float = 0.0
    max_bystanders: int = 2

    def pixel_scale(self, width: int) -> float:
        """Factor from the pixel thresholds as configured to pixels of an image ``width`` wide."""
        return (width / float(self.pixels_at_width)) ** 2 if self.pixels_at_width else 1.0

    def __post_init__(self):
        self.parts = tuple(self.parts)
        self.light_events = tuple(self.light_events)
        self.angle_fraction = tuple(float(x) for x in self.angle_fraction)
        self.lamp_emission = tuple(float(x) for x in self.lamp_emission)
        bad = [p for p in self.parts if p not in MOVABLE_PARTS]
        if bad:
            raise ValueError(f"EditConfig.parts: unknown movable parts {bad}; expected {MOVABLE_PARTS}")
        bad = [e for e in self.light_events if e not in LIGHT_EVENTS]
        if bad:
            raise ValueError(f"EditConfig.light_events: unknown {bad}; expected {tuple(LIGHT_EVENTS)}")
        for name, value, allowed in (
            ("warp", self.warp, WARPS),
            ("interior", self.interior, INTERIOR_MODES),
            ("envmap", self.envmap, ENVMAP_MODES),
        ):
            if value not in allowed:
                raise ValueError(f"EditConfig.{name}: {value!r}, expected one of {allowed}")
        e_lo, e_hi = self.lamp_emission
        if not (0.0 < e_lo <= e_hi < float("inf")):
            raise ValueError(f"EditConfig.lamp_emission: expected 0 < lo <= hi, got {self.lamp_emission}")
        lo, hi = self.angle_fraction
        if not (0.0 <= lo <= hi <= 1.0):
            raise ValueError(f"EditConfig.angle_fraction: expected 0 <= lo <= hi <= 1, got {self.angle_fraction}")
        if not (0.0 <= self.p_human <= 1.0):
            raise ValueError(f"EditConfig.p_human: expected a probability in [0, 1], got {self.p_human}")
        if not (0.0 <= self.p_bystander <= 1.0):
            raise ValueError(f"EditConfig.p_bystander: expected a probability in [0, 1], got {self.p_bystander}")
        if self.max_bystanders < 0:
            raise ValueError(f"EditConfig.max_bystanders: expected >= 0, got {self.max_bystanders}")
        if self.max_parts < 1:
            raise ValueError(f"EditConfig.max_parts: expected >= 1, got {self.max_parts}")

    @classmethod
    def from_dict(cls, d: dict) -> EditConfig:
        known = set(cls.__dataclass_fields__)
        extra = sorted(set(d) - known)
        if extra:
            raise ValueError(f"edit config: unknown keys {extra}; expected some of {sorted(known)}")
        return cls(**d)


@dataclass
class CarEdit:
    """The edit drawn for one car: part motions, light state items and the lamps' emission (None: the
    middle of ``EditConfig.lamp_emission``)."""

    car_index: int
    motions: tuple[PartMotion, ...] = ()
    light_items: tuple[str, ...] = ()
    lamp_emission: float | None = None

    @property
    def empty(self) -> bool:
        return not self.motions and not self.light_items


@dataclass
class CarStats:
    """What the sampler knows about a car in the scene (computed by the caller from the render)."""

    visible_pixels: int
    own_pixels: int  # pixels of the car rendered alone (0 when unknown)
    truncation: float
    behind_camera: bool
    part_pixels: dict[str, int] = field(default_factory=dict)  # visible source pixels per part
    ignore_fraction: float = 0.0


def draw_edit(
    car_index: int, parts, part_pixels: dict[str, int], config: EditConfig, rng: np.random.Generator
) -> CarEdit:
    """Draw motions and lamps for one car (parts: its ``PartAnnotation``)."""
    choosable = [
        p
        for p in config.parts
        if p in parts.parts and parts.parts[p].hinge is not None and part_pixels.get(p, 0) >= config.min_part_pixels
    ]
    do_move = bool(choosable) and rng.random() < config.p_movable
    # A light event is drawn only if a lamp it lights is visible: the state must be seen in the image.
    lamps = [
        e
        for e in config.light_events
        if any(
            p in parts.parts and part_pixels.get(p, 0) >= config.min_lamp_pixels
            for item in LIGHT_EVENTS[e]
            for p in LIGHT_STATE_PARTS[item]
        )
    ]
    has_lamps = bool(lamps)
    do_light = has_lamps and bool(lamps) and rng.random() < config.p_lights
    if not do_move and not do_light:
        if choosable:
            do_move = True
        elif has_lamps and lamps:
            do_light = True
    motions: list[PartMotion] = []
    if do_move:
        k = int(rng.integers(1, min(config.max_parts, len(choosable)) + 1))
        for name in rng.choice(choosable, size=k, replace=False):
            lo_deg, hi_deg = parts.parts[str(name)].angle_range_deg
            f = rng.uniform(*config.angle_fraction)
            motions.append(PartMotion(str(name), float(np.deg2rad(lo_deg + f * (hi_deg - lo_deg)))))
        motions.sort(key=lambda m: MOVABLE_PARTS.index(m.part))
    light_items: tuple[str, ...] = ()
    emission = None
    if do_light:
        light_items = LIGHT_EVENTS[str(rng.choice(lamps))]
        emission = float(rng.uniform(*config.lamp_emission))
    return CarEdit(car_index=car_index, motions=tuple(motions), light_items=light_items, lamp_emission=emission)


def plan_edits(
    scene, stats: list[CarStats], config: EditConfig, rng: np.random.Generator
) -> tuple[list[CarEdit], Counter]:
    """Choose the cars to edit and draw their edits.

    Returns:
        edits (in scene order) and a Counter of skip reasons (``SKIP_REASONS``) plus ``edited``.
    """
    reasons: Counter = Counter()
    if config.pixels_at_width:
        a = config.pixel_scale(scene.size[1])
        config = replace(
            config,
            pixels_at_width=None,
            min_area=config.min_area * a,
            min_part_pixels=config.min_part_pixels * a,
            min_lamp_pixels=config.min_lamp_pixels * a,
        )
    eligible = []
    for i, (car, st) in enumerate(zip(scene.cars, stats, strict=True)):
        if car.parts is None or not car.parts.parts:
            reasons["no_parts"] += 1
        elif st.behind_camera:
            reasons["behind_camera"] += 1
        elif st.visible_pixels < config.min_area:
            reasons["too_small"] += 1
        elif car.visible_rate < config.min_visible_rate or (
            st.own_pixels > 0 and st.visible_pixels < config.min_visible_fraction * st.own_pixels
        ):
            reasons["occluded"] += 1
        elif st.truncation > config.max_truncation:
            reasons["truncated"] += 1
        elif st.ignore_fraction > 0.5:
            reasons["ignore"] += 1
        else:
            eligible.append(i)
    # One uniform draw per car in scene order keeps the plan reproducible whatever the filters did.
    draws = rng.random(len(scene.cars))
    chosen = [i for i in eligible if draws[i] < config.p_edit]
    reasons["not_sampled"] += len(eligible) - len(chosen)
    if len(chosen) > config.max_edits:
        keep = sorted(rng.choice(chosen, size=config.max_edits, replace=False).tolist())
        reasons["max_edits"] += len(chosen) - len(keep)
        chosen = keep
    edits = []
    for i in chosen:
        e = draw_edit(i, scene.cars[i].parts, stats[i].part_pixels, config, rng)
        if e.empty:
            reasons["no_visible_part"] += 1
            continue
        edits.append(e)
    reasons["edited"] += len(edits)
    return edits, reasons
