"""Labels of an edited scene, read from the final scene state (so they agree with the pixels).

Per car with visible pixels: instance mask (its pixels in the final image: for an edited car the silhouette
of the opened car, minus what nearer cars hide), part mask (the union of its parts in a non-default state,
visible pixels; empty for unedited cars and for light-only edits it is the lit lamps), bbox from the mask,
category (2 when any state item is set, else 1) and the 12-item state vector (``augment.vocab``). Masks are
rendered from the poses, so ApolloCar3D sources (which ship no masks) get them too. A car whose visible
pixels lie mostly inside the dataset's ``ignore_mask`` is flagged ``ignore`` (COCO ``iscrowd``-like).

Encoding to COCO RLE is the datamodules' job; these are plain boolean arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from augment.masks import bbox_from_mask
from augment.raster import Raster
from augment.vocab import NUM_STATES, STATE_INDEX, category_from_states


@dataclass
class CarLabel:
    """Annotation of one car in the (edited) image.

    Attributes:
        car_index: index into ``Scene.cars``; car_id: dataset model id.
        category: ``CATEGORY_CAR`` (1) or ``CATEGORY_CAR_UNCOMMON`` (2).
        states: (12,) int64 0/1 in ``STATE_ITEMS`` order.
        bbox: (x, y, w, h) float, pixels, tight around ``mask`` (pixel squares: x1 = max col + 1).
        area: number of mask pixels.
        mask: (H, W) bool instance mask; part_mask: (H, W) bool dynamic-part mask.
        parts: movable parts opened and lamps lit, by name.
        pose: (6,) the source pose; ignore: mostly inside the ignore mask.
    """

    car_index: int
    car_id: int
    category: int
    states: np.ndarray
    bbox: tuple[float, float, float, float]
    area: int
    mask: np.ndarray
    part_mask: np.ndarray
    parts: list[str] = field(default_factory=list)
    pose: np.ndarray | None = None
    ignore: bool = False


def state_vector(items: list[str] | tuple[str, ...]) -> np.ndarray:
    """(12,) int64 with the named state items set."""
    s = np.zeros(NUM_STATES, dtype=np.int64)
    for it in items:
        s[STATE_INDEX[it]] = 1
    return s


def build_labels(
    state: Raster,
    cars: list,
    edits: dict[int, dict],
    ignore_mask: np.ndarray | None = None,
    ignore_fraction: float = 0.5,
) -> list[CarLabel]:
    """Labels of every visible car.

    Args:
        state: final full-scene fragments (``mesh_id`` = car index owning each pixel).
        cars: ``Scene.cars``.
        edits: car index -> {"states": list of state items, "parts": list of names,
            "part_mask": (H, W) bool pixels the car's edited parts covered when composited}.
        ignore_mask: (H, W) bool or None.
    """
    H, W = state.mesh_id.shape
    labels: list[CarLabel] = []
    flat = state.mesh_id.ravel()
    # One pass over the image: the owned pixels grouped by car (no per-car full-image comparison).
    pix = np.flatnonzero(flat >= 0)
    owners = flat[pix]
    counts = np.bincount(owners, minlength=len(cars)) if len(cars) else np.zeros(0, int)
    pix = pix[np.argsort(owners, kind="stable")]
    starts = np.concatenate([[0], np.cumsum(counts)])
    for i, car in enumerate(cars):
        if counts[i] == 0:
            continue
        mask = np.zeros((H, W), dtype=bool)
        mask.ravel()[pix[starts[i] : starts[i + 1]]] = True
        e = edits.get(i)
        if e is not None and e["states"]:
            states = state_vector(e["states"])
            part_mask = e["part_mask"] & mask
            parts = list(e["parts"])
        else:
            states = np.zeros(NUM_STATES, dtype=np.int64)
            part_mask = np.zeros((H, W), dtype=bool)
            parts = []
        ignore = False
        if ignore_mask is not None:
            ignore = bool(np.count_nonzero(ignore_mask & mask) > ignore_fraction * counts[i])
        labels.append(
            CarLabel(
                car_index=i,
                car_id=int(car.car_id),
                category=category_from_states(states),
                states=states,
                bbox=bbox_from_mask(mask),
                area=int(counts[i]),
                mask=mask,
                part_mask=part_mask,
                parts=parts,
                pose=np.asarray(car.pose, dtype=np.float64),
                ignore=ignore,
            )
        )
    return labels
