"""A source scene for VUS editing: image, intrinsics and posed, part-annotated cars; and its depth.

The editing stages share three things defined here:

* :class:`Scene` / :class:`SceneCar`: what the source sample provides (ApolloCar3D, the synthetic
  world, or a test fixture).
* :class:`ModelData`: per-model data computed once and cached (split vertices so a part can move without
  stretching the body, per-part face masks, face normals). Workers edit thousands of samples with the same
  few dozen models, so nothing here is recomputed per sample.
* :func:`render_scene`: the full-scene z-buffer of every car (``Raster.mesh_id`` = car index), used for
  occlusion-correct compositing and for every car's instance mask.

Frames follow ``augment.camera``: model frame as stored, camera x right / y down / z forward, metres.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from augment.camera import pose_to_rt
from augment.parts import PartAnnotation
from augment.raster import Raster, rasterize, vertex_normals
from augment.vocab import PART_NAMES

#: Index of each part name in ``PART_NAMES``; ``ModelData.face_part`` stores these (-1 = body).
PART_INDEX = {name: i for i, name in enumerate(PART_NAMES)}


@dataclass
class SceneCar:
    """One posed car of a source image.

    Attributes:
        vertices: (V, 3) float64 model frame, metres, as stored in the model file.
        faces: (F, 3) int64 0-based.
        pose: (6,) ``[roll, pitch, yaw, x, y, z]`` (ApolloCar3D convention, see ``augment.camera``).
        parts: the model's ``vusnet-parts/1`` annotation, or None (the car can then only be labelled).
        model: model name (cache key together with the arrays' identity).
        car_id: dataset model id, -1 when unknown.
        visible_rate, area: as in ApolloCar3D car_poses (1.0 / 0 when the source has none).
    """

    vertices: np.ndarray
    faces: np.ndarray
    pose: np.ndarray
    parts: PartAnnotation | None = None
    model: str = ""
    car_id: int = -1
    visible_rate: float = 1.0
    area: float = 0.0


@dataclass
class Scene:
    """A source sample.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        K: (3, 3) float64 intrinsics of ``image`` (scale with ``augment.camera.scale_intrinsics``).
        cars: the posed cars; their index is the ``mesh_id`` of :func:`render_scene`.
        ignore_mask: optional (H, W) bool, True where the dataset marks unlabelled regions.
        image_id: free-form identifier carried into the labels.
    """

    image: np.ndarray
    K: np.ndarray
    cars: list[SceneCar] = field(default_factory=list)
    ignore_mask: np.ndarray | None = None
    image_id: str = ""

    @property
    def size(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return int(self.image.shape[0]), int(self.image.shape[1])


@dataclass
class ModelData:
    """Per-model arrays, computed once per (vertices, faces, parts) and cached.

    The mesh is *split*: every annotated part gets its own copy of its vertices, so moving the part moves
    only its faces (shared boundary vertices would otherwise stretch body faces). Face order and face ids
    are those of the model file.

    Attributes:
        vertices: (V', 3) float64 model frame, split copy (V' >= V).
        faces: (F, 3) int64 indices into ``vertices``.
        face_part: (F,) int16 index into ``PART_NAMES``, -1 for body faces.
        part_faces: name -> (N,) int64 face ids of the part.
        part_vertices: name -> (M,) int64 indices into ``vertices`` that belong only to this part.
        face_normals: (F, 3) float64 unit outward-ish normals ``(v1 - v0) x (v2 - v0)`` in the model frame.
        vertex_normals: (V', 3) float64 unit area-weighted normals of the split mesh, model frame (a part's
            vertices average only that part's faces, so they turn rigidly with it); zero where the adjacent
            faces cancel.
        centre: (3,) float64 bounding-box centre of the model, model frame.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_part: np.ndarray
    part_faces: dict[str, np.ndarray]
    part_vertices: dict[str, np.ndarray]
    face_normals: np.ndarray
    vertex_normals: np.ndarray
    centre: np.ndarray


def _build_model_data(vertices: np.ndarray, faces: np.ndarray, parts: PartAnnotation | None) -> ModelData:
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n_faces = faces.shape[0]
    face_part = np.full(n_faces, -1, dtype=np.int16)
    part_faces: dict[str, np.ndarray] = {}
    if parts is not None:
        for name, part in parts.parts.items():
            if part.faces.size and part.faces.max() >= n_faces:
                raise ValueError(
                    f"part annotation {parts.model!r}: parts.{name}.faces has index "
                    f"{int(part.faces.max())}, the model has {n_faces} faces"
                )
            face_part[part.faces] = PART_INDEX[name]
            part_faces[name] = part.faces.astype(np.int64)
    new_vertices = [vertices]
    new_faces = faces.copy()
    part_vertices: dict[str, np.ndarray] = {}
    next_index = vertices.shape[0]
    for name, fids in part_faces.items():
        used = np.unique(faces[fids])
        remap = np.full(vertices.shape[0], -1, dtype=np.int64)
        remap[used] = next_index + np.arange(used.size)
        new_faces[fids] = remap[faces[fids]]
        new_vertices.append(vertices[used])
        part_vertices[name] = next_index + np.arange(used.size)
        next_index += used.size
    split = np.concatenate(new_vertices, axis=0)
    tri = split[new_faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.maximum(norm, 1e-20)
    centre = 0.5 * (vertices.min(0) + vertices.max(0))
    return ModelData(
        vertices=split,
        faces=np.ascontiguousarray(new_faces),
        face_part=face_part,
        part_faces=part_faces,
        part_vertices=part_vertices,
        face_normals=normals,
        vertex_normals=vertex_normals(split, new_faces),
        centre=centre,
    )


class _ModelCache:
    """Small LRU keyed by the identity of a car's arrays (models are loaded once and shared)."""

    def __init__(self, capacity: int = 256):
        self.capacity = capacity
        self._items: OrderedDict[tuple[int, int, int], tuple[object, object, object, ModelData]] = OrderedDict()

    def get(self, car: SceneCar) -> ModelData:
        key = (id(car.vertices), id(car.faces), id(car.parts))
        hit = self._items.get(key)
        # Keeping references to the keyed objects makes ids unique while the entry lives.
        if hit is not None and hit[0] is car.vertices and hit[1] is car.faces and hit[2] is car.parts:
            self._items.move_to_end(key)
            return hit[3]
        data = _build_model_data(car.vertices, car.faces, car.parts)
        self._items[key] = (car.vertices, car.faces, car.parts, data)
        if len(self._items) > self.capacity:
            self._items.popitem(last=False)
        return data


_MODEL_CACHE = _ModelCache()


def model_data(car: SceneCar) -> ModelData:
    """The cached :class:`ModelData` of ``car``'s model (built on first use)."""
    return _MODEL_CACHE.get(car)


def posed_vertices(car: SceneCar, vertices: np.ndarray | None = None) -> np.ndarray:
    """(V', 3) float64 camera-frame split vertices of ``car`` (or of ``vertices``, model frame)."""
    R, t = pose_to_rt(car.pose)
    v = model_data(car).vertices if vertices is None else vertices
    return v @ R.T + t


class RasterPool:
    """Reusable raster buffers by shape, so per-sample rendering allocates nothing after warm-up.

    A buffer handed out by :meth:`get` is valid until the next :meth:`get` of the same ``slot``.
    """

    def __init__(self):
        self._buffers: dict[tuple[str, int, int], Raster] = {}

    def get(self, slot: str, height: int, width: int) -> Raster:
        key = (slot, height, width)
        r = self._buffers.get(key)
        if r is None:
            if len(self._buffers) > 32:
                self._buffers.clear()
            r = Raster.empty(height, width)
            self._buffers[key] = r
            return r
        # bary is only read where face_id >= 0, so it needs no reset.
        r.depth.fill(np.inf)
        r.face_id.fill(-1)
        r.backface.fill(False)
        r.mesh_id.fill(-1)
        return r


def render_scene(scene: Scene, pool: RasterPool | None = None) -> Raster:
    """Full-scene z-buffer of all cars, ``mesh_id`` = index into ``scene.cars``.

    Cars entirely behind the camera contribute nothing (the rasteriser clips at the near plane).
    Returns a fresh :class:`Raster`, or a pooled one valid until the pool's next ``"scene"`` request.
    """
    h, w = scene.size
    raster = Raster.empty(h, w) if pool is None else pool.get("scene", h, w)
    for i, car in enumerate(scene.cars):
        data = model_data(car)
        rasterize(posed_vertices(car), data.faces, scene.K, h, w, out=raster, mesh_id=i)
    return raster


@dataclass(frozen=True)
class Crop:
    """An axis-aligned pixel window ``[x0, x1) x [y0, y1)`` of the image."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def height(self) -> int:
        return self.y1 - self.y0

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def slices(self) -> tuple[slice, slice]:
        return slice(self.y0, self.y1), slice(self.x0, self.x1)

    def empty(self) -> bool:
        return self.x1 <= self.x0 or self.y1 <= self.y0

    def shift_K(self, K: np.ndarray) -> np.ndarray:
        """Intrinsics of the cropped image (principal point moved by the window origin)."""
        Kc = np.array(K, dtype=np.float64)
        Kc[0, 2] -= self.x0
        Kc[1, 2] -= self.y0
        return Kc


def projected_crop(
    points_cam: np.ndarray, K: np.ndarray, height: int, width: int, margin: int = 2, near: float = 0.05
) -> Crop:
    """Image window covering the projection of camera-frame points, clipped to the image.

    Points behind ``near`` are ignored; if some are behind and some in front, the projection of a mesh
    crossing the camera plane is unbounded, so the window is the whole image.
    """
    z = points_cam[:, 2]
    front = z >= near
    if not front.any():
        return Crop(0, 0, 0, 0)
    if not front.all():
        return Crop(0, 0, width, height)
    p = points_cam @ np.asarray(K, dtype=np.float64).T
    u = p[:, 0] / p[:, 2]
    v = p[:, 1] / p[:, 2]
    x0 = int(np.clip(np.floor(u.min()) - margin, 0, width))
    x1 = int(np.clip(np.ceil(u.max()) + margin + 1, 0, width))
    y0 = int(np.clip(np.floor(v.min()) - margin, 0, height))
    y1 = int(np.clip(np.ceil(v.max()) + margin + 1, 0, height))
    return Crop(x0, y0, x1, y1)
