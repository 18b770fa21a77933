"""Image/target transform of the VUS network: torchvision's, plus the dynamic-part masks.

torchvision's ``GeneralizedRCNNTransform`` resizes only ``boxes``, ``masks`` and ``keypoints`` of a target
and pastes only ``masks`` back at inference. The VUS targets carry ``part_masks`` (N, H, W) uint8 aligned
with ``masks``, and the network predicts a part mask per detection; both must follow the same resize.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchvision.models.detection.roi_heads import paste_masks_in_image
from torchvision.models.detection.transform import GeneralizedRCNNTransform


class VUSTransform(GeneralizedRCNNTransform):
    """``GeneralizedRCNNTransform`` that takes uint8 images, resizes ``part_masks`` and pastes part masks.

    Images: (3, H, W) float in [0, 1] or uint8 in [0, 255] (what the datasets hand on: a quarter of the
    bytes through the DataLoader queue and the host-to-device copy; the conversion runs on the device).

    Training: ``target['part_masks']`` (N, H, W) is resized with exactly the same interpolation as
    ``target['masks']`` (both are stacked and resized in one call), so a part mask stays inside its
    instance mask at every scale. Inference: ``result['part_masks']`` (N, 1, M, M) probabilities in the
    RoI frame are pasted into the original image like ``masks`` -> (N, 1, H0, W0) float in [0, 1].
    """

    def normalize(self, image: Tensor) -> Tensor:
        if image.dtype == torch.uint8:
            image = image.float().div_(255.0)
        return super().normalize(image)

    def resize(self, image: Tensor, target: dict[str, Tensor] | None = None):
        if target is None or "part_masks" not in target:
            return super().resize(image, target)
        if "masks" not in target:
            raise ValueError("target has 'part_masks' but no 'masks': the VUS target contract needs both (N, H, W)")
        masks, parts = target["masks"], target.pop("part_masks")
        if parts.shape != masks.shape:
            raise ValueError(f"target 'part_masks' shape {tuple(parts.shape)} != 'masks' shape {tuple(masks.shape)}")
        n = masks.shape[0]
        target["masks"] = torch.cat([masks, parts.to(masks.dtype)], dim=0)
        image, target = super().resize(image, target)
        both = target["masks"]
        target["masks"], target["part_masks"] = both[:n], both[n:]
        return image, target

    def postprocess(
        self,
        result: list[dict[str, Tensor]],
        image_shapes: list[tuple[int, int]],
        original_image_sizes: list[tuple[int, int]],
    ) -> list[dict[str, Tensor]]:
        if self.training:
            return result
        parts = [r.pop("part_masks", None) for r in result]
        result = super().postprocess(result, image_shapes, original_image_sizes)
        for r, p, size in zip(result, parts, original_image_sizes, strict=True):
            if p is not None:
                # Boxes are already in original-image pixels here, as paste_masks_in_image expects.
                r["part_masks"] = paste_masks_in_image(p, r["boxes"], size)
        return result
