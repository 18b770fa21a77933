"""Occlusion-correct compositing of an edited car into the image with the full scene depth.

The full-scene raster (every car, ``mesh_id`` = car index) is the running state of the image: depth and
owner per pixel. An edited car's layer (its opened render plus the revealed pixels its moved parts left)
wins a pixel only where it is nearer than every *other* car there, so cars in front stay in front and an
opened part may cover cars behind it. Its own old pixels are always replaced. The layer lives in a crop
clipped to the image, so parts that swing outside the frame are clipped.
"""

from __future__ import annotations

import numpy as np

from augment.edit.scene import Crop
from augment.raster import Raster


def composite_layer(
    image: np.ndarray,
    state: Raster,
    car_index: int,
    crop: Crop,
    layer_rgb: np.ndarray,
    layer_mask: np.ndarray,
    layer_depth: np.ndarray,
    layer_face: np.ndarray,
    layer_backface: np.ndarray,
) -> np.ndarray:
    """Paste a car's layer where it is visible and update the scene state in place.

    Args:
        image: (H, W, 3) uint8, modified in place.
        state: full-scene fragments (modified in place: depth, face_id, mesh_id, backface).
        car_index: the edited car.
        crop: the layer's window.
        layer_rgb: (h, w, 3) float32 colours; layer_mask: (h, w) bool where the layer has a surface.
        layer_depth: (h, w) camera z, metres; layer_face / layer_backface: (h, w) fragments of the layer.
    Returns:
        (h, w) bool, the pixels the layer won.
    """
    sl = crop.slices
    owner = state.mesh_id[sl]
    depth = state.depth[sl]
    other = (owner >= 0) & (owner != car_index)
    won = layer_mask & ~(other & (depth <= layer_depth))
    img = image[sl]
    img[won] = np.clip(layer_rgb[won] + 0.5, 0, 255).astype(np.uint8)
    owner[won] = car_index
    depth[won] = layer_depth[won]
    state.face_id[sl][won] = layer_face[won]
    state.backface[sl][won] = layer_backface[won]
    return won
