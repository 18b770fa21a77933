"""The project's shared vocabulary: state-vector order, part names, categories.

Defined once here and imported everywhere else (DESIGN.md, "Contracts").
"""

from __future__ import annotations

import numpy as np

#: The 12 binary state items, in the order of the paper's dataset table.
STATE_ITEMS: tuple[str, ...] = (
    "bonnet_lifted",
    "trunk_lifted",
    "door_fl_open",
    "door_fr_open",
    "door_bl_open",
    "door_br_open",
    "headlight_left_turn",
    "headlight_right_turn",
    "taillight_left_turn",
    "taillight_right_turn",
    "taillight_stop",
    "alarm",
)
NUM_STATES = len(STATE_ITEMS)
STATE_INDEX = {name: i for i, name in enumerate(STATE_ITEMS)}

#: The authors' release annotates only the first six items.
RELEASE_STATE_ITEMS = STATE_ITEMS[:6]

#: Left/right state pairs, swapped by a horizontal image flip (the car's own left/right
#: becomes the mirrored car's right/left).
STATE_FLIP_PAIRS: tuple[tuple[str, str], ...] = (
    ("door_fl_open", "door_fr_open"),
    ("door_bl_open", "door_br_open"),
    ("headlight_left_turn", "headlight_right_turn"),
    ("taillight_left_turn", "taillight_right_turn"),
)


def state_flip_permutation() -> list[int]:
    """Index permutation p such that ``flipped = states[..., p]`` for a horizontal flip."""
    perm = list(range(NUM_STATES))
    for a, b in STATE_FLIP_PAIRS:
        ia, ib = STATE_INDEX[a], STATE_INDEX[b]
        perm[ia], perm[ib] = ib, ia
    return perm


MOVABLE_PARTS: tuple[str, ...] = ("bonnet", "trunk", "door_fl", "door_fr", "door_bl", "door_br")
SEMANTIC_PARTS: tuple[str, ...] = ("headlight_left", "headlight_right", "taillight_left", "taillight_right")
PART_NAMES: tuple[str, ...] = MOVABLE_PARTS + SEMANTIC_PARTS

#: Left/right part pairs, swapped by a horizontal image flip (as the state items are).
PART_FLIP_PAIRS: tuple[tuple[str, str], ...] = (
    ("door_fl", "door_fr"),
    ("door_bl", "door_br"),
    ("headlight_left", "headlight_right"),
    ("taillight_left", "taillight_right"),
)
PART_FLIP = {**dict(PART_FLIP_PAIRS), **{b: a for a, b in PART_FLIP_PAIRS}}

#: The state item set when a movable part is opened.
PART_OPEN_STATE = {
    "bonnet": "bonnet_lifted",
    "trunk": "trunk_lifted",
    "door_fl": "door_fl_open",
    "door_fr": "door_fr_open",
    "door_bl": "door_bl_open",
    "door_br": "door_br_open",
}

#: Light states and the semantic parts each one lights.
LIGHT_STATE_PARTS = {
    "headlight_left_turn": ("headlight_left",),
    "headlight_right_turn": ("headlight_right",),
    "taillight_left_turn": ("taillight_left",),
    "taillight_right_turn": ("taillight_right",),
    "taillight_stop": ("taillight_left", "taillight_right"),
    "alarm": SEMANTIC_PARTS,
}

#: COCO categories of the VUS format.
CATEGORY_CAR = 1
CATEGORY_CAR_UNCOMMON = 2
CATEGORY_PERSON = 3
CATEGORIES: tuple[dict, ...] = (
    {"id": CATEGORY_CAR, "name": "car", "supercategory": "vehicle"},
    {"id": CATEGORY_CAR_UNCOMMON, "name": "car_uncommon", "supercategory": "vehicle"},
    {"id": CATEGORY_PERSON, "name": "person", "supercategory": "person"},
)


def category_from_states(states: np.ndarray) -> int:
    """``CATEGORY_CAR_UNCOMMON`` (2) when any state item is set, else ``CATEGORY_CAR`` (1)."""
    return CATEGORY_CAR_UNCOMMON if np.any(states) else CATEGORY_CAR


INTERACTION_LABELS: tuple[str, ...] = ("get_in", "get_out", "place_luggage", "remove_luggage", "repair_engine")
