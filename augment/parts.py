"""The ``vusnet-parts/1`` part annotation of a car CAD model: 6 movable + 4 semantic parts with hinges.

One JSON file per model, coordinates in the model frame as stored in the model file::

    {"format": "vusnet-parts/1", "model": "biaozhi-liangxiang",
     "frame": {"front": [0, 0, 1], "left": [1, 0, 0], "up": [0, -1, 0]},
     "parts": {
       "door_fl": {"kind": "movable", "faces": [0-based face indices],
                   "hinge": {"origin": [x, y, z], "direction": [dx, dy, dz]},
                   "angle_range_deg": [0, 70]},
       "headlight_left": {"kind": "semantic", "faces": [...]}}}

``frame`` gives the car's own front, left and up as unit vectors of the model frame. A hinge's
direction is signed so that a positive angle (right-hand rule) opens the part away from the body.
Parts may be absent (a two-door model has no back doors); parts present must not share faces.

Corrections: a person may edit the file itself, or keep a small ``<model>.override.json`` beside it
(:func:`apply_override`); ``vusnet-parts annotate`` applies the override each time it rewrites the file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from augment.io import write_text
from augment.vocab import MOVABLE_PARTS, PART_NAMES, SEMANTIC_PARTS

FORMAT = "vusnet-parts/1"


class PartAnnotationError(ValueError):
    """A part annotation file is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class Hinge:
    """Motion axis of a movable part (model frame, metres). ``direction`` is unit length."""

    origin: np.ndarray
    direction: np.ndarray


@dataclass
class Part:
    name: str
    kind: str  # "movable" | "semantic"
    faces: np.ndarray  # (N,) int64, 0-based, sorted, unique
    hinge: Hinge | None = None
    angle_range_deg: tuple[float, float] | None = None


@dataclass
class PartAnnotation:
    model: str
    frame: dict[str, np.ndarray]
    parts: dict[str, Part] = field(default_factory=dict)
    #: The quality record of the automatic annotator (``augment.annotate.checks``): the overall verdict,
    #: each check's verdict with its figures and the problems found. ``None`` for hand-made files.
    checks: dict | None = None

    def movable(self) -> list[str]:
        return [n for n in MOVABLE_PARTS if n in self.parts]

    def semantic(self) -> list[str]:
        return [n for n in SEMANTIC_PARTS if n in self.parts]

    def face_labels(self, num_faces: int) -> np.ndarray:
        """(F,) int16 index into ``PART_NAMES`` per face, -1 for body faces."""
        labels = np.full(num_faces, -1, dtype=np.int16)
        for i, name in enumerate(PART_NAMES):
            if name in self.parts:
                labels[self.parts[name].faces] = i
        return labels

    def to_json(self) -> dict:
        parts = {}
        for name in PART_NAMES:
            if name not in self.parts:
                continue
            p = self.parts[name]
            d: dict = {"kind": p.kind, "faces": [int(i) for i in p.faces]}
            if p.hinge is not None:
                d["hinge"] = {
                    "origin": [float(x) for x in p.hinge.origin],
                    "direction": [float(x) for x in p.hinge.direction],
                }
            if p.angle_range_deg is not None:
                d["angle_range_deg"] = [float(x) for x in p.angle_range_deg]
            parts[name] = d
        doc = {
            "format": FORMAT,
            "model": self.model,
            "frame": {k: [float(x) for x in v] for k, v in self.frame.items()},
            "parts": parts,
        }
        if self.checks is not None:
            doc["checks"] = self.checks
        return doc


def _vec3(value, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise PartAnnotationError(f"{where}: expected 3 numbers, got {value!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise PartAnnotationError(f"{where}: expected 3 finite numbers, got {value!r}")
    return arr


def parse_parts(data: dict, source: str = "<dict>", num_faces: int | None = None) -> PartAnnotation:
    """Validate a decoded ``vusnet-parts/1`` document; errors name ``source`` and the field."""
    if not isinstance(data, dict):
        raise PartAnnotationError(f"{source}: expected a JSON object")
    if data.get("format") != FORMAT:
        raise PartAnnotationError(f"{source}: field 'format' must be {FORMAT!r}, got {data.get('format')!r}")
    model = data.get("model")
    if not isinstance(model, str) or not model:
        raise PartAnnotationError(f"{source}: field 'model' must be a non-empty string")
    frame_in = data.get("frame")
    if not isinstance(frame_in, dict):
        raise PartAnnotationError(f"{source}: field 'frame' must be an object with front, left, up")
    frame = {}
    for axis in ("front", "left", "up"):
        v = _vec3(frame_in.get(axis), f"{source}: frame.{axis}")
        n = np.linalg.norm(v)
        if n < 1e-9:
            raise PartAnnotationError(f"{source}: frame.{axis} has zero length")
        frame[axis] = v / n
    parts_in = data.get("parts")
    if not isinstance(parts_in, dict):
        raise PartAnnotationError(f"{source}: field 'parts' must be an object")
    parts: dict[str, Part] = {}
    owner: dict[int, str] = {}
    for name, p in parts_in.items():
        where = f"{source}: parts.{name}"
        if name not in PART_NAMES:
            raise PartAnnotationError(f"{where}: unknown part (expected one of {', '.join(PART_NAMES)})")
        if not isinstance(p, dict):
            raise PartAnnotationError(f"{where}: expected an object")
        kind = "movable" if name in MOVABLE_PARTS else "semantic"
        if p.get("kind", kind) != kind:
            raise PartAnnotationError(f"{where}.kind: must be {kind!r}, got {p.get('kind')!r}")
        try:
            raw = np.asarray(p.get("faces")).reshape(-1)
            faces = raw.astype(np.int64)
        except (TypeError, ValueError):
            raise PartAnnotationError(f"{where}.faces: expected a list of integers") from None
        if raw.dtype.kind not in "iu" and raw.size:  # a face index 1.5 must not become face 1
            as_float = raw.astype(np.float64)
            bad = np.flatnonzero(~(np.isfinite(as_float) & (as_float == np.round(as_float))))
            if bad.size:
                raise PartAnnotationError(f"{where}.faces: expected integer face indices, got {as_float[bad[0]]}")
        if faces.size == 0:
            raise PartAnnotationError(f"{where}.faces: empty (omit the part instead)")
        if faces.min() < 0 or (num_faces is not None and faces.max() >= num_faces):
            raise PartAnnotationError(
                f"{where}.faces: index out of range [0, {num_faces}): min {faces.min()}, max {faces.max()}"
            )
        faces = np.unique(faces)
        for fi in faces:
            other = owner.get(int(fi))
            if other is not None:
                raise PartAnnotationError(f"{where}.faces: face {int(fi)} also belongs to part {other!r}")
            owner[int(fi)] = name
        hinge = None
        angle_range = None
        if kind == "movable":
            h = p.get("hinge")
            if not isinstance(h, dict):
                raise PartAnnotationError(f"{where}.hinge: required for a movable part")
            origin = _vec3(h.get("origin"), f"{where}.hinge.origin")
            direction = _vec3(h.get("direction"), f"{where}.hinge.direction")
            n = np.linalg.norm(direction)
            if n < 1e-9:
                raise PartAnnotationError(f"{where}.hinge.direction: zero length")
            hinge = Hinge(origin=origin, direction=direction / n)
            rng = p.get("angle_range_deg", [0.0, 70.0])
            try:
                lo, hi = (float(x) for x in rng)
            except (TypeError, ValueError):
                raise PartAnnotationError(f"{where}.angle_range_deg: expected [min, max] degrees") from None
            if not (0.0 <= lo <= hi <= 180.0):
                raise PartAnnotationError(f"{where}.angle_range_deg: expected 0 <= min <= max <= 180, got {rng}")
            angle_range = (lo, hi)
        parts[name] = Part(name=name, kind=kind, faces=faces, hinge=hinge, angle_range_deg=angle_range)
    checks = data.get("checks")
    if checks is not None and not isinstance(checks, dict):
        raise PartAnnotationError(f"{source}: field 'checks' must be an object")
    return PartAnnotation(model=model, frame=frame, parts=parts, checks=checks)


def load_parts(path: str | Path, num_faces: int | None = None) -> PartAnnotation:
    """Read and validate a part annotation file; ``num_faces`` enables the face-range check."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise PartAnnotationError(f"{path}: no such part annotation file") from None
    except json.JSONDecodeError as e:
        raise PartAnnotationError(f"{path}: not valid JSON ({e})") from None
    return parse_parts(data, str(path), num_faces)


def save_parts(annotation: PartAnnotation, path: str | Path) -> None:
    """Write the annotation atomically (a reader never sees a half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(annotation.to_json(), separators=(",", ":")))


OVERRIDE_FORMAT = "vusnet-parts-override/1"


def apply_override(
    annotation: PartAnnotation, data: dict, source: str = "<override>", num_faces: int | None = None
) -> PartAnnotation:
    """Apply a person's corrections to an annotation; returns a new, validated annotation.

    Override document (``<model>.override.json``)::

        {"format": "vusnet-parts-override/1",
         "frame": {"front": [...], "left": [...], "up": [...]},          # optional, replaces the frame
         "parts": {
           "door_bl": null,                                            # remove the part
           "door_fl": {"add_faces": [...], "remove_faces": [...],      # edit the face set (a face
                       "hinge": {...}, "angle_range_deg": [0, 60]},    #   added here leaves other parts)
           "bonnet": {"faces": [...]}}}                                # replace the face set

    Errors name ``source`` and the field.
    """
    if not isinstance(data, dict) or data.get("format") != OVERRIDE_FORMAT:
        raise PartAnnotationError(f"{source}: field 'format' must be {OVERRIDE_FORMAT!r}")
    doc = annotation.to_json()
    if "frame" in data:
        doc["frame"] = data["frame"]
    edits = data.get("parts", {})
    if not isinstance(edits, dict):
        raise PartAnnotationError(f"{source}: field 'parts' must be an object")
    parts = doc["parts"]
    for name, edit in edits.items():
        where = f"{source}: parts.{name}"
        if name not in PART_NAMES:
            raise PartAnnotationError(f"{where}: unknown part (expected one of {', '.join(PART_NAMES)})")
        if edit is None:
            parts.pop(name, None)
            continue
        if not isinstance(edit, dict):
            raise PartAnnotationError(f"{where}: expected an object or null")
        unknown = set(edit) - {"faces", "add_faces", "remove_faces", "hinge", "angle_range_deg"}
        if unknown:
            raise PartAnnotationError(f"{where}: unknown field(s) {sorted(unknown)}")
        p = parts.setdefault(name, {"kind": "movable" if name in MOVABLE_PARTS else "semantic", "faces": []})
        faces = set(int(i) for i in edit.get("faces", p["faces"]))
        added = set(int(i) for i in edit.get("add_faces", []))
        faces |= added
        faces -= set(int(i) for i in edit.get("remove_faces", []))
        p["faces"] = sorted(faces)
        taken = faces if ("faces" in edit or added) else set()
        for other, q in parts.items():  # a face given to this part leaves every other part
            if other != name and taken:
                q["faces"] = [i for i in q["faces"] if i not in taken]
        for key in ("hinge", "angle_range_deg"):
            if key in edit:
                p[key] = edit[key]
    for name in [n for n, q in parts.items() if not q["faces"]]:
        parts.pop(name)
    return parse_parts(doc, f"{source} (applied)", num_faces)


def load_override(path: str | Path) -> dict:
    """Read an override document (validated when applied by :func:`apply_override`)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise PartAnnotationError(f"{path}: not valid JSON ({e})") from None
