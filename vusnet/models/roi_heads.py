"""RoI heads of the VUS network: box + instance mask (torchvision) + part mask + state vector (+ person
keypoints).

torchvision's ``RoIHeads.forward`` keeps the proposal-to-GT assignment (``matched_idxs``) local, so a head
that needs per-RoI targets beyond boxes/masks cannot be bolted on from outside. This class overrides
``forward`` only, reusing torchvision's sampling (``select_training_samples``), box loss, mask loss,
post-processing and mask inference; the extra ground truth (part masks, states) follows each sampled
proposal through :func:`vusnet.models.heads.gather_per_roi`. With a keypoint head (``person_head`` of
the network) positive RoIs matched to a person also train torchvision's keypoint branch (its loss,
``keypointrcnn_loss``, counts only keypoints with visibility > 0).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torchvision.models.detection.roi_heads import (
    RoIHeads,
    fastrcnn_loss,
    keypointrcnn_inference,
    keypointrcnn_loss,
    maskrcnn_inference,
    maskrcnn_loss,
)

from vusnet.models.heads import (
    CropMemory,
    CropPartStateHead,
    balanced_subset,
    gather_per_roi,
    jittered_copies,
    part_mask_loss,
    part_targets,
    state_loss,
)

#: Key of the network's normalised input batch in the features dict the RoI heads get when a
#: :class:`~vusnet.models.heads.CropPartStateHead` reads it (the RoI poolers read only the FPN levels).
IMAGE_KEY = "image"


def _input_batch(features: dict[str, Tensor]) -> Tensor:
    """The network's normalised input batch in the features dict (what a crop head reads)."""
    if IMAGE_KEY not in features:
        raise KeyError(f"VUSRoIHeads: the crop head needs the input batch as features[{IMAGE_KEY!r}]")
    return features[IMAGE_KEY]


class VUSRoIHeads(RoIHeads):
    """``RoIHeads`` with a (K+1)-channel mask predictor and a state head.

    Extra arguments over torchvision's ``RoIHeads`` (all keyword):
        num_classes: K, box classes including background (3: background, car, car_uncommon).
        part_head: the mask predictor has K+1 channels and the last one is the class-agnostic dynamic-part
            mask, trained on RoIs matched to ``uncommon_label`` only (L_part).
        state_head: module mapping features to (P, num_states) logits, or None.
        state_source: ``mask_branch`` (input: the mask head's conv features, the paper) or ``box_branch``
            (input: ``state_roi_pool`` 7x7 RoIAlign features, the authors' release).
        crop_head: a :class:`~vusnet.models.heads.CropPartStateHead` that gives the part mask (with
            ``part_head``) and the state vector (in place of ``state_head``) from crops of the input image
            (``features[IMAGE_KEY]``); the mask predictor then has K channels. None: the paper's heads.
        crop_rois: with a crop head, the extra training RoIs of every uncommon-state GT car that go to the
            crop head only (jittered copies as for ``uncommon_rois``; the crop head is cheap, the FPN mask
            branch is not). The crop head trains on these and on the multi-task RoIs its losses use (with
            ``state_on=uncommon``, those matched to uncommon cars only).
        crop_memory, crop_memory_batch: with a crop head, the last ``crop_memory`` crops of uncommon cars
            it trained on are kept (:class:`~vusnet.models.heads.CropMemory`, in the checkpoints), and
            each step it also trains on ``crop_memory_batch`` of them drawn at random: cars of earlier
            steps, as a batch of many cars would hold. 0: no memory.
        state_on: ``all`` (every positive RoI; common cars learn the all-zero vector) or ``uncommon``.
        part_pos_weight: positive-pixel weight of L_part.
        uncommon_rois: extra RoIs of every uncommon-state GT car in the multi-task (mask) branch: the GT box
            and ``uncommon_rois - 1`` jittered copies (:func:`~vusnet.models.heads.jittered_copies`) join the
            box sample's positive RoIs for L_mask, L_part and L_state, so each edited car trains the part and
            state heads every step whatever the RPN proposes (early in training few proposals overlap a
            car). 0: only the box sample's positives (torchvision, the paper).
        roi_jitter: side jitter of those copies, a fraction of the box's width / height (<= 0.1).
        mask_rois_per_image: at most this many of an image's positive box-sample RoIs train the multi-task
            branch (L_mask, L_part, L_state), the GT instances taking turns
            (:func:`~vusnet.models.heads.balanced_subset`); the ``uncommon_rois`` come on top. Once the RPN
            finds the cars the box sample holds up to a quarter of ``box_batch_size_per_image`` positives
            per image, several per car, and the mask branch's four convs and deconvolution on all of them
            become the largest cost of a training step. 0: every positive (torchvision, the paper).
        part_loss_weight, state_loss_weight: factors of L_part and L_state in the returned losses (1: the
            paper's plain sum of the terms).
        state_pos_weight: weight of the set items in L_state's cross-entropy (1: the paper).
        person_label: the person class when the heads have a keypoint branch (torchvision's
            ``keypoint_roi_pool / keypoint_head / keypoint_predictor`` keywords): RoIs matched to a person
            train the keypoint branch and are left out of L_state (people have no state vector). None: no
            person class.

    Training returns losses ``loss_classifier, loss_box_reg, loss_mask[, loss_part][, loss_state]
    [, loss_keypoint]`` (``loss_part`` and ``loss_state`` times their weights). Inference adds per image
    ``part_masks`` (n, 1, M, M) probabilities (pasted by the transform), ``states`` (n, num_states)
    probabilities and, with a keypoint branch, ``keypoints`` (n, K, 3) ``x, y, 1`` and ``keypoints_scores``
    (n, K) for detections labelled person (zeros for others).
    """

    def __init__(
        self,
        *args,
        num_classes: int,
        part_head: bool = True,
        state_head: nn.Module | None = None,
        state_source: str = "mask_branch",
        state_roi_pool: nn.Module | None = None,
        crop_head: CropPartStateHead | None = None,
        crop_rois: int = 0,
        crop_memory: int = 0,
        crop_memory_batch: int = 64,
        state_on: str = "all",
        part_pos_weight: float = 10.0,
        uncommon_rois: int = 0,
        roi_jitter: float = 0.1,
        mask_rois_per_image: int = 0,
        part_loss_weight: float = 1.0,
        state_loss_weight: float = 1.0,
        state_pos_weight: float = 1.0,
        uncommon_label: int = 2,
        person_label: int | None = None,
        **kwargs,
    ):
        super().__init__(*args, **kwargs)
        if state_source not in ("mask_branch", "box_branch"):
            raise ValueError(f"model.state_head: expected mask_branch or box_branch, got {state_source!r}")
        if state_on not in ("all", "uncommon"):
            raise ValueError(f"model.state_on: expected 'all' or 'uncommon', got {state_on!r}")
        if state_source == "box_branch" and state_head is not None and state_roi_pool is None:
            raise ValueError("state_source=box_branch needs state_roi_pool")
        self.num_classes = num_classes
        self.part_head = part_head
        self.state_head = state_head
        self.state_source = state_source
        self.state_roi_pool = state_roi_pool
        self.crop_head = crop_head
        if crop_head is not None and state_head is not None:
            raise ValueError("VUSRoIHeads: crop_head gives the state vector; pass state_head=None with it")
        if crop_head is not None and part_head != (crop_head.part is not None):
            raise ValueError("VUSRoIHeads: part_head and the crop head's part output must agree")
        self.state_on = state_on
        self.part_pos_weight = float(part_pos_weight)
        if uncommon_rois < 0:
            raise ValueError(f"model.uncommon_rois: expected >= 0, got {uncommon_rois}")
        for name, value in (("part_loss_weight", part_loss_weight), ("state_loss_weight", state_loss_weight)):
            if value < 0:
                raise ValueError(f"model.{name}: expected >= 0, got {value}")
        if state_pos_weight <= 0:
            raise ValueError(f"model.state_pos_weight: expected > 0, got {state_pos_weight}")
        self.uncommon_rois = int(uncommon_rois)
        if crop_rois < 0:
            raise ValueError(f"model.crop_rois: expected >= 0, got {crop_rois}")
        self.crop_rois = int(crop_rois)
        self.crop_memory: CropMemory | None = None
        if crop_memory:
            if crop_head is None or crop_head.part is None:
                raise ValueError("model.crop_memory needs model.crop_head with the part mask (model.part_head)")
            if crop_memory_batch < 1:
                raise ValueError(f"model.crop_memory_batch: expected >= 1, got {crop_memory_batch}")
            states = 0 if crop_head.state is None else crop_head.state[-1].out_features
            self.crop_memory = CropMemory(crop_memory, crop_head.crop_size, crop_head.resolution, states)
        self.crop_memory_batch = int(crop_memory_batch)
        if mask_rois_per_image < 0:
            raise ValueError(f"model.mask_rois_per_image: expected >= 0 (0: every positive), got {mask_rois_per_image}")
        self.mask_rois_per_image = int(mask_rois_per_image)
        self.roi_jitter = float(roi_jitter)
        if self.uncommon_rois or self.crop_rois:
            copies = max(self.uncommon_rois, self.crop_rois)
            jittered_copies(torch.zeros(0, 4), copies, self.roi_jitter, (1, 1))  # validates
        self.part_loss_weight = float(part_loss_weight)
        self.state_loss_weight = float(state_loss_weight)
        self.state_pos_weight = float(state_pos_weight)
        self.uncommon_label = uncommon_label
        self.person_label = person_label
        if self.has_keypoint() and person_label is None:
            raise ValueError("VUSRoIHeads: a keypoint branch needs person_label")

    def _box_outputs(self, features, boxes: list[Tensor], image_shapes) -> tuple[Tensor, Tensor]:
        """The box branch on ``boxes``: class logits (P, K) and box regression (P, 4 K)."""
        return self.box_predictor(self.box_head(self.box_roi_pool(features, boxes, image_shapes)))

    @property
    def has_states(self) -> bool:
        """Whether the heads predict the state vector (a state head or the crop head's state output)."""
        return self.state_head is not None or (self.crop_head is not None and self.crop_head.state is not None)

    def _part_state_logits(
        self, features, rois: list[Tensor], image_shapes, mask_features: Tensor, mask_logits: Tensor
    ) -> tuple[Tensor | None, Tensor | None]:
        """Part logits (P, M, M) and state logits (P, S) of the multi-task RoIs (None where the heads have
        no such output): from the crop head, or the mask predictor's extra channel and the state head."""
        if self.crop_head is not None:
            return self.crop_head(self.crop_head.crops(_input_batch(features), rois))
        part = mask_logits[:, self.num_classes] if self.part_head else None
        if self.state_head is None:
            return part, None
        if self.state_source == "mask_branch":
            return part, self.state_head(mask_features)
        return part, self.state_head(self.state_roi_pool(features, rois, image_shapes))

    def forward(
        self,
        features: dict[str, Tensor],
        proposals: list[Tensor],
        image_shapes: list[tuple[int, int]],
        targets: list[dict[str, Tensor]] | None = None,
    ) -> tuple[list[dict[str, Tensor]], dict[str, Tensor]]:
        if self.training:
            if targets is None:
                raise ValueError("VUSRoIHeads: targets are required in training mode")
            return [], self._forward_train(features, proposals, image_shapes, targets)
        return self._forward_inference(features, proposals, image_shapes), {}

    def _forward_train(self, features, proposals, image_shapes, targets) -> dict[str, Tensor]:
        proposals, matched_idxs, labels, regression_targets = self.select_training_samples(proposals, targets)
        class_logits, box_regression = self._box_outputs(features, proposals, image_shapes)
        loss_classifier, loss_box_reg = fastrcnn_loss(class_logits, box_regression, labels, regression_targets)
        losses = {"loss_classifier": loss_classifier, "loss_box_reg": loss_box_reg}

        # Positive RoIs and the GT instance each one is matched to (kept, unlike torchvision's forward),
        # at most ``mask_rois_per_image`` of them, plus the extra RoIs of uncommon-state cars (``uncommon_rois``).
        pos_props, pos_idx = [], []
        for props, lab, idx, t, shape in zip(proposals, labels, matched_idxs, targets, image_shapes, strict=True):
            pos = torch.where(lab > 0)[0]
            if self.mask_rois_per_image:
                pos = pos[balanced_subset(idx[pos], self.mask_rois_per_image)]
            extra_props, extra_idx = self.uncommon_roi_copies(t["boxes"], t["labels"], shape, self.uncommon_rois)
            pos_props.append(torch.cat([props[pos], extra_props.to(props.dtype)]))
            pos_idx.append(torch.cat([idx[pos], extra_idx.to(idx.device)]))

        mask_features = self.mask_head(self.mask_roi_pool(features, pos_props, image_shapes))
        mask_logits = self.mask_predictor(mask_features)
        gt_labels = [t["labels"] for t in targets]
        losses["loss_mask"] = maskrcnn_loss(
            mask_logits[:, : self.num_classes], pos_props, [t["masks"] for t in targets], gt_labels, pos_idx
        )
        multi_props, multi_idx = pos_props, pos_idx
        recalled = crops = None
        if self.crop_head is not None:
            multi_props, multi_idx = self._crop_training_rois(pos_props, pos_idx, targets, image_shapes)
            part_logits, logits, crops, recalled = self._crop_training_logits(features, multi_props)
        else:
            part_logits, logits = self._part_state_logits(
                features, multi_props, image_shapes, mask_features, mask_logits
            )
        gt_parts = [t["part_masks"] for t in targets] if part_logits is not None else None
        prepared = None  # the crop RoIs' part targets, computed once for L_part and the memory
        if self.crop_memory is not None and gt_parts is not None:
            prepared = part_targets(
                multi_props, gt_parts, gt_labels, multi_idx, self.uncommon_label, self.crop_head.resolution
            )
        if part_logits is not None:
            losses["loss_part"] = part_mask_loss(
                part_logits,
                multi_props,
                gt_parts,
                gt_labels,
                multi_idx,
                self.uncommon_label,
                self.part_pos_weight,
                extra=None if recalled is None else (recalled["part_logits"], recalled["parts"]),
                prepared=prepared,
            )
            if self.part_loss_weight != 1.0:
                losses["loss_part"] = losses["loss_part"] * self.part_loss_weight
        if logits is not None:
            gt_states = gather_per_roi([t["states"] for t in targets], multi_idx)
            keep = None
            if self.state_on == "uncommon":
                keep = gather_per_roi(gt_labels, multi_idx) == self.uncommon_label
            elif self.person_label is not None:
                keep = gather_per_roi(gt_labels, multi_idx) != self.person_label
            if recalled is not None and recalled["state_logits"] is not None:
                keep = torch.ones(len(logits), dtype=torch.bool, device=logits.device) if keep is None else keep
                logits = torch.cat([logits, recalled["state_logits"]])
                gt_states = torch.cat([gt_states, recalled["states"].to(gt_states.dtype)])
                keep = torch.cat([keep, torch.ones(len(recalled["states"]), dtype=torch.bool, device=keep.device)])
            losses["loss_state"] = state_loss(logits, gt_states, keep, pos_weight=self.state_pos_weight)
            if self.state_loss_weight != 1.0:
                losses["loss_state"] = losses["loss_state"] * self.state_loss_weight
        if self.has_keypoint():
            kp_loss = self._keypoint_loss(features, proposals, labels, matched_idxs, image_shapes, targets)
            losses["loss_keypoint"] = kp_loss
        if prepared is not None and crops is not None:
            self._remember(crops, prepared, multi_idx, targets)
        return losses

    def _crop_training_logits(self, features, rois: list[Tensor]):
        """The crop head on its training RoIs and, with a memory, on ``crop_memory_batch`` recalled crops
        in the same pass: ``(part_logits, state_logits, crops, recalled)``, where ``recalled`` (None without
        a memory or while it is empty) holds the recalled entries' logits and targets."""
        crops = self.crop_head.crops(_input_batch(features), rois)
        memory = None if self.crop_memory is None else self.crop_memory.sample(self.crop_memory_batch)
        if memory is None:
            part, states = self.crop_head(crops)
            return part, states, crops, None
        n = len(crops)
        part, states = self.crop_head(torch.cat([crops, memory[0].to(crops.dtype)]))
        recalled = {
            "part_logits": part[n:],
            "parts": memory[1],
            "state_logits": None if states is None else states[n:],
            "states": memory[2],
        }
        return part[:n], None if states is None else states[:n], crops, recalled

    @torch.no_grad()
    def _remember(self, crops: Tensor, prepared, matched_idxs: list[Tensor], targets) -> None:
        """Store this step's crops of uncommon cars with their part targets (``prepared``, from
        :func:`~vusnet.models.heads.part_targets`) and states."""
        keep, parts = prepared
        if parts is None:
            return
        if self.crop_head.state is not None:
            states = gather_per_roi([t["states"] for t in targets], matched_idxs)[keep]
        else:
            states = parts.new_zeros(len(parts), 1)
        self.crop_memory.add(crops[keep], parts, states)

    def _crop_training_rois(self, pos_props, pos_idx, targets, image_shapes) -> tuple[list[Tensor], list[Tensor]]:
        """The crop head's training RoIs per image and their GT indices: the multi-task RoIs its losses
        use (with ``state_on=uncommon``, those matched to uncommon cars) and
        ``crop_rois`` jittered copies of each uncommon GT car."""
        props_out, idx_out = [], []
        for props, idx, t, shape in zip(pos_props, pos_idx, targets, image_shapes, strict=True):
            if self.state_on == "uncommon":
                keep = t["labels"][idx] == self.uncommon_label
                props, idx = props[keep], idx[keep]
            extra_props, extra_idx = self.uncommon_roi_copies(t["boxes"], t["labels"], shape, self.crop_rois)
            props_out.append(torch.cat([props, extra_props.to(props.dtype)]))
            idx_out.append(torch.cat([idx, extra_idx.to(idx.device)]))
        return props_out, idx_out

    def uncommon_roi_copies(
        self, gt_boxes: Tensor, gt_labels: Tensor, image_shape, copies: int
    ) -> tuple[Tensor, Tensor]:
        """Extra training RoIs of one image: ``copies`` per GT car labelled ``uncommon_label`` (the box
        and jittered copies, :func:`~vusnet.models.heads.jittered_copies`), (R, 4) xyxy pixels, and the GT
        index of each, (R,) int64. Empty when ``copies`` is 0 or the image has no such car."""
        cars = torch.where(gt_labels == self.uncommon_label)[0]
        if not copies or len(cars) == 0:
            return gt_boxes.new_zeros(0, 4), torch.zeros(0, dtype=torch.int64, device=gt_boxes.device)
        boxes = jittered_copies(gt_boxes[cars], copies, self.roi_jitter, tuple(image_shape))
        return boxes, cars.repeat_interleave(copies)

    def _keypoint_loss(self, features, proposals, labels, matched_idxs, image_shapes, targets) -> Tensor:
        """torchvision's keypoint loss on the RoIs matched to a person (cars' RoIs have no keypoints)."""
        props, idx = [], []
        for p, lab, m in zip(proposals, labels, matched_idxs, strict=True):
            person = torch.where(lab == self.person_label)[0]
            props.append(p[person])
            idx.append(m[person])
        logits = self.keypoint_predictor(self.keypoint_head(self.keypoint_roi_pool(features, props, image_shapes)))
        return keypointrcnn_loss(logits, props, [t["keypoints"] for t in targets], idx)

    def keypoints_of(self, features, boxes: list[Tensor], image_shapes) -> tuple[list[Tensor], list[Tensor]]:
        """Keypoints predicted for given boxes (resized-image pixels): per image (n, K, 3) ``x, y, 1`` and
        (n, K) scores (heatmap logits)."""
        if sum(len(b) for b in boxes) == 0:
            k = self.keypoint_predictor.out_channels
            return [b.new_zeros(0, k, 3) for b in boxes], [b.new_zeros(0, k) for b in boxes]
        logits = self.keypoint_predictor(self.keypoint_head(self.keypoint_roi_pool(features, boxes, image_shapes)))
        return keypointrcnn_inference(logits, boxes)

    def mask_branch(self, features, boxes: list[Tensor], image_shapes) -> dict[str, Tensor | None]:
        """The multi-task (mask) branch on given boxes, concatenated over images: ``mask_features``
        (n, 256, 14, 14) (the mask head's conv output, which the state head also reads), ``part_masks``
        (n, M, M) part probabilities in the box frame (None without a part head) and ``states`` (n, S)
        probabilities (None without a state head). The VHI network's vehicle and spatial streams use it."""
        mask_features = self.mask_head(self.mask_roi_pool(features, boxes, image_shapes))
        mask_logits = self.mask_predictor(mask_features)
        parts, states = self._part_state_logits(features, boxes, image_shapes, mask_features, mask_logits)
        return {
            "mask_features": mask_features,
            "part_masks": None if parts is None else parts.sigmoid(),
            "states": None if states is None else states.sigmoid(),
        }

    def uncommon_share(self, features, boxes: list[Tensor], image_shapes, car_label: int) -> Tensor:
        """The box classifier on given boxes: ``P(uncommon) / (P(car) + P(uncommon))``, (n,) float32, how
        it ranks a car's two classes once the car is found (the evaluator's ``gtbox_uncommon_auc``)."""
        logits, _ = self._box_outputs(features, boxes, image_shapes)
        p = logits.float().softmax(-1)
        u, c = p[:, self.uncommon_label], p[:, car_label]
        return u / (u + c).clamp_min(torch.finfo(p.dtype).tiny)

    def _forward_inference(self, features, proposals, image_shapes) -> list[dict[str, Tensor]]:
        class_logits, box_regression = self._box_outputs(features, proposals, image_shapes)
        boxes, scores, labels = self.postprocess_detections(class_logits, box_regression, proposals, image_shapes)
        result = [{"boxes": b, "labels": lab, "scores": s} for b, s, lab in zip(boxes, scores, labels, strict=True)]

        mask_features = self.mask_head(self.mask_roi_pool(features, boxes, image_shapes))
        mask_logits = self.mask_predictor(mask_features)
        for r, prob in zip(result, maskrcnn_inference(mask_logits[:, : self.num_classes], labels), strict=True):
            r["masks"] = prob
        counts = [len(b) for b in boxes]
        parts, states = self._part_state_logits(features, boxes, image_shapes, mask_features, mask_logits)
        if parts is not None:
            for r, p in zip(result, parts[:, None].sigmoid().split(counts, dim=0), strict=True):
                r["part_masks"] = p
        if states is not None:
            for r, st in zip(result, states.sigmoid().split(counts, dim=0), strict=True):
                r["states"] = st
        if self.has_keypoint():
            people = [lab == self.person_label for lab in labels]
            person_boxes = [b[p] for b, p in zip(boxes, people, strict=True)]
            kps, kp_scores = self.keypoints_of(features, person_boxes, image_shapes)
            k = self.keypoint_predictor.out_channels
            for r, b, p, kp, sc in zip(result, boxes, people, kps, kp_scores, strict=True):
                r["keypoints"] = b.new_zeros(len(b), k, 3)
                r["keypoints"][p] = kp
                r["keypoints_scores"] = b.new_zeros(len(b), k)
                r["keypoints_scores"][p] = sc
        return result
