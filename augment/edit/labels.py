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


def pixels_by_car(mesh_id: np.ndarray, num_cars: int) -> tuple[np.ndarray, np.ndarray]:
    """The flat indices of the pixels each car owns, grouped by car in one pass over the image.

    Args:
        mesh_id: (H, W) int car index owning each pixel (``Raster.mesh_id``), -1 where no car is.
        num_cars: number of cars (car indices are 0..num_cars-1).

    Returns:
        pix: (P,) int64 flat indices of the owned pixels, car 0's first, each car's in raster order;
        starts: (num_cars + 1,) int64: car i owns ``pix[starts[i]:starts[i + 1]]``.
    """
    flat = mesh_id.ravel()
    pix = np.flatnonzero(flat >= 0)
    owners = flat[pix]
    counts = np.bincount(owners, minlength=num_cars) if num_cars else np.zeros(0, np.int64)
    # A stable sort of 16-bit keys is a radix sort (linear time): the same order as sorting the int32 ids.
    keys = owners.astype(np.int16) if num_cars <= np.iinfo(np.int16).max else owners
    pix = pix[np.argsort(keys, kind="stable")]
    return pix, np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def bbox_from_pixels(pix: np.ndarray, width: int) -> tuple[float, float, float, float]:
    """Tight (x, y, w, h) of the pixels at flat indices ``pix`` of an image ``width`` wide (pixel-square
    units, as :func:`augment.masks.bbox_from_mask` gives for their mask); zeros when there are none."""
    if pix.size == 0:
        return (0.0, 0.0, 0.0, 0.0)
    rows, cols = np.divmod(pix, width)
    r0, r1 = int(rows[0]), int(rows[-1])  # flat indices in raster order: rows ascending
    c0, c1 = int(cols.min()), int(cols.max())
    return (float(c0), float(r0), float(c1 - c0 + 1), float(r1 - r0 + 1))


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
    # One pass over the image: the owned pixels grouped by car (no per-car full-image comparison); boxes
    # and ignore counts come from each car's own pixels.
    pix, starts = pixels_by_car(state.mesh_id, len(cars))
    counts = np.diff(starts)
    ignore_flat = None if ignore_mask is None else ignore_mask.ravel()
    for i, car in enumerate(cars):
        if counts[i] == 0:
            continue
        own = pix[starts[i] : starts[i + 1]]
        mask = np.zeros((H, W), dtype=bool)
        mask.ravel()[own] = True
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
        if ignore_flat is not None:
            ignore = bool(np.count_nonzero(ignore_flat[own]) > ignore_fraction * counts[i])
        labels.append(
            CarLabel(
                car_index=i,
                car_id=int(car.car_id),
                category=category_from_states(states),
                states=states,
                bbox=bbox_from_pixels(own, W),
                area=int(counts[i]),
                mask=mask,
                part_mask=part_mask,
                parts=parts,
                pose=np.asarray(car.pose, dtype=np.float64),
                ignore=ignore,
            )
        )
    return labels
