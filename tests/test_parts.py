"""The ``vusnet-parts/1`` format: validation errors, round trip, override files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from augment.parts import (
    FORMAT,
    OVERRIDE_FORMAT,
    PartAnnotationError,
    apply_override,
    load_parts,
    parse_parts,
    save_parts,
)


def _doc(**parts):
    base = {
        "door_fl": {
            "kind": "movable",
            "faces": [0, 1, 2],
            "hinge": {"origin": [1, 0, 0], "direction": [0, -1, 0]},
            "angle_range_deg": [0, 70],
        },
        "headlight_left": {"kind": "semantic", "faces": [5, 6]},
    }
    base.update(parts)
    return {
        "format": FORMAT,
        "model": "m",
        "frame": {"front": [0, 0, 2], "left": [-1, 0, 0], "up": [0, -1, 0]},
        "parts": {k: v for k, v in base.items() if v is not None},
    }


def test_parse_normalises_frame_and_hinge():
    ann = parse_parts(_doc(), num_faces=10)
    assert np.allclose(ann.frame["front"], [0, 0, 1])
    assert np.allclose(ann.parts["door_fl"].hinge.direction, [0, -1, 0])
    assert ann.movable() == ["door_fl"] and ann.semantic() == ["headlight_left"]
    labels = ann.face_labels(10)
    assert labels[0] == 2 and labels[5] == 6 and labels[9] == -1


@pytest.mark.parametrize(
    "edit, match",
    [
        ({"wheel": {"faces": [3]}}, "unknown part"),
        ({"headlight_left": {"faces": [5, 10]}}, "out of range"),
        ({"headlight_left": {"faces": [2, 7]}}, "also belongs to part 'door_fl'"),
        ({"door_fl": {"faces": [0], "hinge": {"origin": [0, 0, 0], "direction": [0, 0, 0]}}}, "zero length"),
        ({"door_fl": {"faces": [0]}}, "hinge: required"),
        ({"headlight_left": {"faces": []}}, "empty"),
    ],
)
def test_validation_errors_name_the_field(edit, match):
    with pytest.raises(PartAnnotationError, match=match):
        parse_parts(_doc(**edit), "x.json", num_faces=10)


def test_save_load_round_trip(tmp_path):
    ann = parse_parts(_doc(), num_faces=10)
    save_parts(ann, tmp_path / "m.json")
    back = load_parts(tmp_path / "m.json", num_faces=10)
    assert back.to_json() == ann.to_json()
    with pytest.raises(PartAnnotationError, match="m.json"):
        load_parts(tmp_path / "m.json", num_faces=2)


def test_override_edits_parts():
    ann = parse_parts(_doc(), num_faces=10)
    ov = {
        "format": OVERRIDE_FORMAT,
        "parts": {
            "door_fl": {"remove_faces": [0], "add_faces": [5], "angle_range_deg": [0, 45]},  # 5 leaves the light
            "bonnet": {"faces": [8, 9], "hinge": {"origin": [0, 0, 1], "direction": [1, 0, 0]}},
        },
    }
    out = apply_override(ann, ov, "o.json", num_faces=10)
    assert out.parts["door_fl"].faces.tolist() == [1, 2, 5]
    assert out.parts["door_fl"].angle_range_deg == (0.0, 45.0)
    assert out.parts["headlight_left"].faces.tolist() == [6]
    assert out.parts["bonnet"].faces.tolist() == [8, 9]
    removed = apply_override(out, {"format": OVERRIDE_FORMAT, "parts": {"bonnet": None}})
    assert "bonnet" not in removed.parts


def test_override_errors():
    ann = parse_parts(_doc(), num_faces=10)
    with pytest.raises(PartAnnotationError, match="format"):
        apply_override(ann, {"parts": {}}, "o.json")
    with pytest.raises(PartAnnotationError, match="o.json: parts.door_fl: unknown field"):
        apply_override(ann, {"format": OVERRIDE_FORMAT, "parts": {"door_fl": {"face": [1]}}}, "o.json")
    with pytest.raises(PartAnnotationError, match="hinge: required"):  # a new movable part needs a hinge
        apply_override(ann, {"format": OVERRIDE_FORMAT, "parts": {"trunk": {"faces": [9]}}}, "o.json")
    # the document survives JSON
    json.dumps(ann.to_json())
