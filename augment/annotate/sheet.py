"""Contact sheet of part annotations: each model with coloured parts and hinge axes from several views.

Rendered with :func:`augment.raster.rasterize` (far, narrow camera, so nearly orthographic) and simple
Lambert shading of unsigned normals; hinge axes are drawn as lines over the part (not occluded).
"""

from __future__ import annotations

import cv2
import numpy as np

from augment.annotate.mesh import face_geometry, view_camera
from augment.parts import PartAnnotation
from augment.raster import rasterize
from augment.vocab import PART_NAMES

#: BGR colour per part (``PART_NAMES`` order); body is light grey.
PART_COLOURS_BGR: dict[str, tuple[int, int, int]] = {
    "bonnet": (30, 30, 200),
    "trunk": (200, 60, 30),
    "door_fl": (40, 200, 40),
    "door_fr": (0, 150, 255),
    "door_bl": (200, 200, 0),
    "door_br": (200, 0, 200),
    "headlight_left": (0, 255, 255),
    "headlight_right": (120, 255, 200),
    "taillight_left": (255, 120, 255),
    "taillight_right": (90, 90, 255),
}
BODY_BGR = (205, 205, 205)

#: Views as (front, left, up) weights of the viewing direction (from the car towards the camera).
VIEWS: dict[str, tuple[float, float, float]] = {
    "left": (0.0, 1.0, 0.15),
    "right": (0.0, -1.0, 0.15),
    "front-left 3/4": (1.0, 0.8, 0.6),
    "rear-right 3/4": (-1.0, -0.8, 0.6),
    "top": (0.02, 0.0, 1.0),
}


def render_view(
    vertices: np.ndarray,
    faces: np.ndarray,
    ann: PartAnnotation | None,
    view: tuple[float, float, float],
    frame: dict[str, np.ndarray],
    size: int = 256,
) -> np.ndarray:
    """(size, size, 3) uint8 BGR image of one model from one view, parts coloured, hinges drawn."""
    centre = 0.5 * (vertices.min(0) + vertices.max(0))
    v = vertices - centre
    radius = float(np.linalg.norm(v, axis=1).max()) * 1.02
    d = view[0] * frame["front"] + view[1] * frame["left"] + view[2] * frame["up"]
    R, eye, K = view_camera(d, -frame["up"], radius, size)
    vc = (v - eye) @ R.T
    r = rasterize(vc, faces, K, size, size)
    _, n, _ = face_geometry(vc, faces)
    light = np.array([0.3, -0.5, -0.8])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.abs(n @ light)
    colour = np.tile(np.array(BODY_BGR, dtype=np.float64), (len(faces), 1))
    if ann is not None:
        for name in PART_NAMES:
            if name in ann.parts:
                colour[ann.parts[name].faces] = PART_COLOURS_BGR[name]
    img = np.full((size, size, 3), 255, dtype=np.uint8)
    m = r.face_id >= 0
    fid = r.face_id[m]
    img[m] = np.clip(colour[fid] * shade[fid, None], 0, 255).astype(np.uint8)
    if ann is not None:
        for name in ann.movable():
            p = ann.parts[name]
            pv = vertices[np.unique(faces[p.faces])]
            t = (pv - p.hinge.origin) @ p.hinge.direction
            a = p.hinge.origin + (t.min() - 0.1) * p.hinge.direction
            b = p.hinge.origin + (t.max() + 0.1) * p.hinge.direction
            ends = (np.stack([a, b]) - centre - eye) @ R.T
            uv = ends[:, :2] / ends[:, 2:3] * K[0, 0] + K[:2, 2]
            p0, p1 = tuple(int(round(x)) for x in uv[0]), tuple(int(round(x)) for x in uv[1])
            cv2.line(img, p0, p1, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.line(img, p0, p1, PART_COLOURS_BGR[name], 1, cv2.LINE_AA)
            # Arrow tip shows the direction's sign (right-hand rule opens the part).
            cv2.circle(img, p1, 3, (0, 0, 0), -1, cv2.LINE_AA)
    return img


def render_sheet(
    items: list[tuple[str, np.ndarray, np.ndarray, PartAnnotation | None]],
    size: int = 256,
    views: dict[str, tuple[float, float, float]] | None = None,
) -> np.ndarray:
    """One row per model ``(label, vertices (V, 3) model frame, faces (F, 3), annotation)``, one column per
    view, a legend row at the bottom. Returns a BGR uint8 image."""
    views = VIEWS if views is None else views
    rows = []
    for label, vertices, faces, ann in items:
        frame = (
            ann.frame
            if ann is not None
            else {"front": np.array([0.0, 0, 1]), "left": np.array([1.0, 0, 0]), "up": np.array([0.0, 1, 0])}
        )
        tiles = [render_view(vertices, faces, ann, w, frame, size) for w in views.values()]
        row = np.concatenate(tiles, axis=1)
        cv2.putText(row, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(row)
    width = size * len(views)
    header = np.full((22, width, 3), 255, dtype=np.uint8)
    for i, name in enumerate(views):
        cv2.putText(header, name, (i * size + 6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    legend = np.full((44, width, 3), 255, dtype=np.uint8)
    x, y = 6, 16
    for name in PART_NAMES:
        if x + 130 > width:
            x, y = 6, y + 20
        cv2.rectangle(legend, (x, y - 10), (x + 12, y + 2), PART_COLOURS_BGR[name], -1)
        cv2.putText(legend, name, (x + 16, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        x += 130
    return np.concatenate([header] + rows + [legend], axis=0)
