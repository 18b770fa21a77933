"""VUS image editing (paper Sec. "Synthesizing VUS Data"): open movable parts, light lamps, label.

Entry point: :func:`edit_scene` (``augment.edit.edit``). Modules, in pipeline order: ``scene`` (source
scene, cached model data, full-scene render), ``sampler`` (what to edit), ``movable`` (eqs. 1-4 warps),
``invisible`` (interior fill, reverse side under an image environment map), ``composite`` (depth-tested
pasting), ``lights`` (lamps with glow), ``labels`` (masks, boxes, state vectors).
"""

from augment.edit.edit import REGIONS, STAGES, EditResult, apply_car_edit, car_stats, edit_scene
from augment.edit.labels import CarLabel, state_vector
from augment.edit.movable import WARPS, PartMotion, knn_fill
from augment.edit.sampler import SKIP_REASONS, CarEdit, EditConfig, plan_edits
from augment.edit.scene import Scene, SceneCar, model_data, render_scene
from augment.masks import bbox_from_mask

__all__ = [
    "REGIONS",
    "STAGES",
    "WARPS",
    "SKIP_REASONS",
    "CarEdit",
    "CarLabel",
    "EditConfig",
    "EditResult",
    "PartMotion",
    "Scene",
    "SceneCar",
    "apply_car_edit",
    "bbox_from_mask",
    "car_stats",
    "edit_scene",
    "knn_fill",
    "model_data",
    "plan_edits",
    "render_scene",
    "state_vector",
]
