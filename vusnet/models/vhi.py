"""The multi-stream VHI network (the paper, Sec. "Multi-Stream Network for VHI Parsing").

For every (person, vehicle) pair of an image (at most 15 people x 15 vehicles, :func:`build_pairs`) four
streams are fused into one logit per interaction of ``augment.vocab.INTERACTION_LABELS``, an
interactiveness logit (TIN) and a part logit per ``augment.vocab.MOVABLE_PARTS``:

- human stream: RoIAlign (7x7) of the person box on the detector's FPN features -> two 3x3 convs (H_c)
  -> global average -> f_h (256);
- pose stream: the person's 17 keypoints (predicted by the detector's keypoint branch) as the 34-d
  box-relative vector in [0, 1] (:func:`pose_vector`) -> two 256-unit FC layers -> f_p;
- vehicle stream: RoIAlign of the vehicle box -> two 3x3 convs (V_c); the VUS network's multi-task
  (mask) branch features of the box -> a 3x3 conv + global average; its predicted 12-item state vector;
  concatenated -> FC -> f_v (256). The branch features, state vector, part mask and keypoints are the
  detector's outputs (no gradient flows back through its heads from the VHI losses; end to end, the
  RoI features of both streams pass gradients to the backbone);
- spatial stream: the HO-RCNN interaction pattern plus the vehicle's predicted dynamic-part mask warped the
  same way (:func:`interaction_pattern`, 3x64x64) -> conv 5x5x64 -> pool 3/2 -> conv 5x5x32 -> pool 3/2
  -> FC 256 (S_c) -> f_s.

Fusion (``fusion``): ``concat`` (the paper's reading: ``[f_h, f_p, f_v, f_s]`` -> 2 FC layers -> heads) or
``late`` (HO-RCNN's and iCAN's: each stream has its own linear heads and the pair's logits are the sum of
the four streams' logits, so no stream has to be read through the others).

Pair score per interaction (iCAN, TIN): ``sigmoid(interaction) * sigmoid(interactiveness) * person score *
vehicle score`` (detection scores; 1 for GT boxes). The description of a pair is its top interaction and
its predicted part, e.g. "person 2 get_out door_fl of vehicle 5" (:func:`describe_pairs`).

Losses (by name): ``loss_vhi_interaction`` (BCE over the interactions), ``loss_vhi_interactiveness``
(BCE), ``loss_vhi_part`` (cross-entropy on positive pairs), plus the detector's own losses when it trains
end to end. Training pairs: every positive pair and ``neg_per_pos`` negatives per positive
(:func:`sample_pairs`), labelled from the GT interaction records (:func:`pair_targets`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.detection.transform import resize_boxes

from augment.vocab import CATEGORY_CAR, CATEGORY_CAR_UNCOMMON, CATEGORY_PERSON, INTERACTION_LABELS, MOVABLE_PARTS
from vusnet.models.vhi_pairs import (
    NEG_PER_POS,
    NUM_KEYPOINTS,
    PATTERN_SIZE,
    build_pairs,
    gt_pairs,
    interaction_pattern,
    pair_targets,
    pose_vector,
    sample_pairs,
)
from vusnet.models.vus_rcnn import VUSMaskRCNN

#: Where training pairs come from.
PAIR_SOURCES = ("gt", "detected")
#: How the four streams are fused (see the module docstring).
FUSIONS = ("concat", "late")
#: The VHI losses, in the order they are returned.
VHI_LOSS_NAMES = ("loss_vhi_interaction", "loss_vhi_interactiveness", "loss_vhi_part")
VEHICLE_LABELS = (CATEGORY_CAR, CATEGORY_CAR_UNCOMMON)


def _conv_stream(in_channels: int, out_channels: int) -> nn.Sequential:
    """Two 3x3 convs + ReLU and a global average: (n, C, 7, 7) RoI features -> (n, out_channels)."""
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(out_channels, out_channels, 3, padding=1),
        nn.ReLU(inplace=True),
        nn.AdaptiveAvgPool2d(1),
        nn.Flatten(1),
    )


class SpatialStream(nn.Module):
    """HO-RCNN's pattern convs (S_c): (n, channels, 64, 64) -> conv 5x5x64 -> max-pool 3/2 -> conv 5x5x32 ->
    max-pool 3/2 -> FC -> (n, out_features)."""

    def __init__(self, channels: int = 3, out_features: int = 256, size: int = PATTERN_SIZE):
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv2d(channels, 64, 5),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 32, 5),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2),
            nn.Flatten(1),
        )
        side = ((size - 4 - 3) // 2 + 1 - 4 - 3) // 2 + 1  # 64 -> 60 -> 29 -> 25 -> 12
        self.fc = nn.Sequential(nn.Linear(32 * side * side, out_features), nn.ReLU(inplace=True))

    def forward(self, pattern: Tensor) -> Tensor:
        return self.fc(self.convs(pattern))


class VHINet(nn.Module):
    """The VUS network as detector plus the multi-stream VHI head (see the module docstring).

    Args:
        detector: the VUS network (``VUSMaskRCNN`` or its kwargs). Detected pairs need its person head
            (``person_head=true``: people and keypoints); its part head and state head feed the spatial and
            vehicle streams where enabled.
        freeze_detector: keep the detector fixed (eval mode, no gradients; the stage "VHI head on a frozen
            detector read from a VUS(+person) checkpoint", ``detector.weights=...``), or train it end to
            end with its own losses next to the VHI losses.
        pairs_from: training pairs from ``gt`` boxes (every GT person x GT vehicle of the image) or
            ``detected`` ones (the detector's kept people and vehicles, together with the GT boxes so every
            positive is seen); each pair is labelled by min(IoU_person, IoU_vehicle) >= ``iou_thresh``
            with a GT interaction. Evaluation reports both settings (``vhi_*`` detected, ``vhi_gt_*`` GT).
        max_people, max_vehicles: the per-image cap of paired boxes (highest scores first).
        box_score_thresh: detections below it are not paired.
        neg_per_pos: negatives kept per positive pair in training (:func:`sample_pairs`).
        use_pose, use_part_channel, use_vehicle_branch: the pose stream; the spatial stream's third
            channel (dynamic-part mask); the vehicle stream's multi-task branch features and state vector.
            The Faster R-CNN baseline turns the last two off.
        hidden: width of the stream features (256, the paper) and of the fusion layers (2 x hidden).
        fusion: ``concat`` (concatenated streams -> 2 FC layers -> heads) or ``late`` (per-stream heads, logits
            summed).
        iou_thresh: pair overlap of a positive.
        labels, parts: interaction and part vocabularies (output order).
    """

    def __init__(
        self,
        detector: VUSMaskRCNN | Mapping,
        freeze_detector: bool = True,
        pairs_from: str = "detected",
        max_people: int = 15,
        max_vehicles: int = 15,
        box_score_thresh: float = 0.05,
        neg_per_pos: int = NEG_PER_POS,
        use_pose: bool = True,
        use_part_channel: bool = True,
        use_vehicle_branch: bool = True,
        hidden: int = 256,
        fusion: str = "concat",
        iou_thresh: float = 0.5,
        labels: Sequence[str] = INTERACTION_LABELS,
        parts: Sequence[str] = MOVABLE_PARTS,
    ):
        super().__init__()
        if pairs_from not in PAIR_SOURCES:
            raise ValueError(f"model.pairs_from: expected one of {PAIR_SOURCES}, got {pairs_from!r}")
        if fusion not in FUSIONS:
            raise ValueError(f"model.vhi.fusion: expected one of {FUSIONS}, got {fusion!r}")
        self.detector = detector if isinstance(detector, nn.Module) else VUSMaskRCNN(**dict(detector))
        heads = self.detector.roi_heads
        if use_part_channel and not heads.part_head:
            raise ValueError("VHINet use_part_channel needs the detector's part head (model.model.part_head=true)")
        if use_vehicle_branch and not heads.has_states:
            raise ValueError("VHINet use_vehicle_branch needs the detector's state head (model.model.state_head)")
        self.freeze_detector = bool(freeze_detector)
        self.pairs_from = pairs_from
        self.max_people, self.max_vehicles = int(max_people), int(max_vehicles)
        self.box_score_thresh = float(box_score_thresh)
        self.neg_per_pos = int(neg_per_pos)
        self.use_pose, self.use_part_channel = bool(use_pose), bool(use_part_channel)
        self.use_vehicle_branch = bool(use_vehicle_branch)
        self.iou_thresh = float(iou_thresh)
        self.labels, self.parts = tuple(labels), tuple(parts)
        if self.freeze_detector:
            for p in self.detector.parameters():
                p.requires_grad_(False)

        c = self.detector.backbone.out_channels
        self.human_stream = _conv_stream(c, hidden)
        self.pose_stream = nn.Sequential(
            nn.Linear(2 * NUM_KEYPOINTS, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, hidden), nn.ReLU(True)
        )
        self.vehicle_stream = _conv_stream(c, hidden)
        vehicle_in = hidden
        if self.use_vehicle_branch:
            self.branch_stream = nn.Sequential(
                nn.Conv2d(256, hidden // 2, 3, padding=1), nn.ReLU(inplace=True), nn.AdaptiveAvgPool2d(1), nn.Flatten(1)
            )
            vehicle_in += hidden // 2 + self.detector.num_states
        self.vehicle_fc = nn.Sequential(nn.Linear(vehicle_in, hidden), nn.ReLU(inplace=True))
        self.spatial_stream = SpatialStream(3 if self.use_part_channel else 2, hidden)
        self.fusion_mode = fusion
        if fusion == "concat":
            self.fusion = nn.Sequential(
                nn.Linear(4 * hidden, 2 * hidden), nn.ReLU(inplace=True), nn.Linear(2 * hidden, hidden), nn.ReLU(True)
            )
            self.interaction_head = nn.Linear(hidden, len(self.labels))
            self.interactiveness_head = nn.Linear(hidden, 1)
            self.part_head = nn.Linear(hidden, len(self.parts))
        else:  # one linear head per stream (human, pose, vehicle, spatial): interactions, interactiveness, parts
            outputs = len(self.labels) + 1 + len(self.parts)
            self.stream_heads = nn.ModuleList(nn.Linear(hidden, outputs) for _ in range(4))

    @property
    def roi_pool(self) -> nn.Module:
        """The detector's 7x7 RoIAlign of its box head (no parameters), shared by the human and vehicle
        streams."""
        return self.detector.roi_heads.box_roi_pool

    # --------------------------------------------------------------------------------------- modes
    def train(self, mode: bool = True):
        super().train(mode)
        if self.freeze_detector:
            self.detector.eval()  # frozen BatchNorm statistics, inference-mode RPN / RoI heads
        return self

    @property
    def loss_names(self) -> tuple[str, ...]:
        own = () if self.freeze_detector else self.detector.loss_names
        return (*own, *VHI_LOSS_NAMES)

    # ------------------------------------------------------------------------------------ features
    def _transform(self, images: list[Tensor], targets: list[dict] | None, full: bool):
        """The detector's resize + normalisation; targets keep only what the VHI streams need unless the
        detector trains (``full``)."""
        if targets is not None and not full:
            keys = ("boxes", "labels", "keypoints", "interactions")
            targets = [{k: t[k] for k in keys if k in t} for t in targets]
        return self.detector.transform(images, targets)

    def _detect(self, image_list, features, boxes_only: bool = False) -> list[dict[str, Tensor]]:
        """The detector's detections in resized-image pixels (inference mode, no gradients); ``boxes_only``:
        boxes, labels and scores without the mask and keypoint branches (training pairs need no more)."""
        det = self.detector
        heads = det.roi_heads
        sizes = image_list.image_sizes
        with torch.no_grad(), _eval_mode(det.rpn, heads):
            proposals, _ = det.rpn(image_list, features)
            if not boxes_only:
                return heads(features, proposals, sizes)[0]
            pooled = heads.box_roi_pool(features, proposals, sizes)
            class_logits, box_regression = heads.box_predictor(heads.box_head(pooled))
            boxes, scores, labels = heads.postprocess_detections(class_logits, box_regression, proposals, sizes)
        return [{"boxes": b, "scores": s, "labels": lab} for b, s, lab in zip(boxes, scores, labels, strict=True)]

    def _detected_boxes(self, detections: list[dict]) -> list[dict[str, Tensor]]:
        """People and vehicles of the detections above ``box_score_thresh`` (with their detection index)."""
        out = []
        for d in detections:
            ok = d["scores"] >= self.box_score_thresh
            person = torch.where(ok & (d["labels"] == CATEGORY_PERSON))[0]
            vehicle = torch.where(ok & _is_vehicle(d["labels"]))[0]
            out.append(
                {
                    "person_boxes": d["boxes"][person],
                    "person_scores": d["scores"][person],
                    "person_index": person,
                    "vehicle_boxes": d["boxes"][vehicle],
                    "vehicle_scores": d["scores"][vehicle],
                    "vehicle_index": vehicle,
                }
            )
        return out

    @staticmethod
    def _gt_boxes(targets: list[dict]) -> list[dict[str, Tensor]]:
        """People and vehicles of the targets, score 1 (with their instance index)."""
        out = []
        for t in targets:
            person = torch.where(t["labels"] == CATEGORY_PERSON)[0]
            vehicle = torch.where(_is_vehicle(t["labels"]))[0]
            ones = t["boxes"].new_ones
            out.append(
                {
                    "person_boxes": t["boxes"][person],
                    "person_scores": ones(len(person)),
                    "person_index": person,
                    "vehicle_boxes": t["boxes"][vehicle],
                    "vehicle_scores": ones(len(vehicle)),
                    "vehicle_index": vehicle,
                }
            )
        return out

    def _cap(self, boxes: dict[str, Tensor]) -> dict[str, Tensor]:
        """The ``max_people`` people and ``max_vehicles`` vehicles of highest score (ties: earlier first), in
        their original order: the only boxes whose stream features are computed."""
        out = {}
        for kind, cap in (("person", self.max_people), ("vehicle", self.max_vehicles)):
            keep = torch.sort(torch.argsort(-boxes[f"{kind}_scores"], stable=True)[:cap]).values
            out.update({k: v[keep] for k, v in boxes.items() if k.startswith(kind)})
        return out

    def _box_features(self, features, image_sizes, boxes: list[dict]) -> list[dict[str, Tensor]]:
        """Per-box stream inputs computed once per box (pairs gather them): f_h, f_p, f_v and the vehicle's
        part mask (M x M, box frame) for the pattern."""
        heads = self.detector.roi_heads
        grad = contextlib.nullcontext() if not self.freeze_detector else torch.no_grad()
        person_boxes = [b["person_boxes"] for b in boxes]
        vehicle_boxes = [b["vehicle_boxes"] for b in boxes]
        with grad:  # end to end, the VHI losses reach the backbone through the RoI features
            person_rois = self.roi_pool(features, person_boxes, image_sizes)
            vehicle_rois = self.roi_pool(features, vehicle_boxes, image_sizes)
        # The detector's branch outputs are inputs of the VHI head, trained by their own losses only (a
        # backward pass through the mask head for every paired vehicle would cost as much as L_mask's).
        with torch.no_grad():
            branch = heads.mask_branch(features, vehicle_boxes, image_sizes)
            if self.use_pose and heads.has_keypoint():
                keypoints = torch.cat(heads.keypoints_of(features, person_boxes, image_sizes)[0])
            else:
                keypoints = person_rois.new_zeros(len(person_rois), NUM_KEYPOINTS, 3)
        all_person = torch.cat(person_boxes)
        f_h = self.human_stream(person_rois)
        f_p = self.pose_stream(pose_vector(keypoints, all_person))
        f_v = [self.vehicle_stream(vehicle_rois)]
        if self.use_vehicle_branch:
            f_v += [self.branch_stream(branch["mask_features"]), branch["states"]]
        f_v = self.vehicle_fc(torch.cat(f_v, dim=1))
        parts = branch["part_masks"] if self.use_part_channel else None
        n_people, n_vehicles = [len(b) for b in person_boxes], [len(b) for b in vehicle_boxes]
        part_split = [None] * len(boxes) if parts is None else parts.split(n_vehicles)
        return [
            {"f_h": h, "f_p": p, "f_v": v, "part_masks": m}
            for h, p, v, m in zip(
                f_h.split(n_people), f_p.split(n_people), f_v.split(n_vehicles), part_split, strict=True
            )
        ]

    def _pair_logits(self, box_set: dict, feats: dict, pi: Tensor, vi: Tensor) -> dict[str, Tensor]:
        """Logits of the pairs (person pi, vehicle vi) of one image."""
        part_masks = None if feats["part_masks"] is None else feats["part_masks"][vi]
        pattern = interaction_pattern(box_set["person_boxes"][pi], box_set["vehicle_boxes"][vi], part_masks)
        streams = [feats["f_h"][pi], feats["f_p"][pi], feats["f_v"][vi], self.spatial_stream(pattern)]
        if self.fusion_mode == "concat":
            fused = self.fusion(torch.cat(streams, dim=1))
            return {
                "interaction": self.interaction_head(fused),
                "interactiveness": self.interactiveness_head(fused)[:, 0],
                "part": self.part_head(fused),
            }
        out = sum(head(f) for head, f in zip(self.stream_heads, streams, strict=True))
        c = len(self.labels)
        return {"interaction": out[:, :c], "interactiveness": out[:, c], "part": out[:, c + 1 :]}

    # ------------------------------------------------------------------------------------- forward
    def forward(self, images: list[Tensor], targets: list[dict] | None = None):
        """Training (with targets): the loss dict (:attr:`loss_names`). Inference: per image the detector's
        detections (input-image pixels) with ``vhi`` (pairs of detected boxes) and, when ``targets`` are
        given, ``vhi_gt`` (pairs of the GT boxes), each from :meth:`predict_pairs`."""
        if self.training:
            if targets is None:
                raise ValueError("VHINet: targets are required in training mode")
            return self._losses(images, targets)
        return self.predict(images, targets)

    def _losses(self, images: list[Tensor], targets: list[dict]) -> dict[str, Tensor]:
        end_to_end = not self.freeze_detector
        image_list, t_targets = self._transform(images, targets, full=end_to_end)
        losses: dict[str, Tensor] = {}
        with torch.no_grad() if self.freeze_detector else contextlib.nullcontext():
            features = self.detector.features(image_list.tensors)
        if end_to_end:
            prepared = self.detector.prepare_targets(t_targets)
            proposals, rpn_losses = self.detector.rpn(image_list, features, prepared)
            _, roi_losses = self.detector.roi_heads(features, proposals, image_list.image_sizes, prepared)
            losses.update(rpn_losses)
            losses.update(roi_losses)
        boxes = self._gt_boxes(t_targets)
        if self.pairs_from == "detected":
            detected = self._detected_boxes(self._detect(image_list, features, boxes_only=True))
            boxes = [_concat_boxes(g, d) for g, d in zip(boxes, detected, strict=True)]
        boxes = [self._cap(b) for b in boxes]
        per_box = self._box_features(features, image_list.image_sizes, boxes)
        logits, labels, parts = [], [], []
        for t, b, f in zip(t_targets, boxes, per_box, strict=True):
            pi, vi = build_pairs(b["person_scores"], b["vehicle_scores"], self.max_people, self.max_vehicles)
            lab, part = pair_targets(b["person_boxes"][pi], b["vehicle_boxes"][vi], gt_pairs(t), len(self.labels))
            keep = sample_pairs(lab, self.neg_per_pos)
            logits.append(self._pair_logits(b, f, pi[keep], vi[keep]))
            labels.append(lab[keep])
            parts.append(part[keep])
        losses.update(self.vhi_losses(logits, labels, parts))
        return losses

    def vhi_losses(self, logits: list[dict], labels: list[Tensor], parts: list[Tensor]) -> dict[str, Tensor]:
        """BCE over the interactions, BCE of interactiveness, part cross-entropy on positive pairs."""
        inter = torch.cat([lg["interaction"] for lg in logits])
        interactive = torch.cat([lg["interactiveness"] for lg in logits])
        part_logits = torch.cat([lg["part"] for lg in logits])
        labels, parts = torch.cat(labels), torch.cat(parts)
        if len(inter) == 0:  # no person or no vehicle in the batch
            zero = inter.sum() * 0 + interactive.sum() * 0 + part_logits.sum() * 0
            return dict.fromkeys(VHI_LOSS_NAMES, zero)
        positive = parts >= 0
        part_loss = F.cross_entropy(part_logits[positive], parts[positive]) if positive.any() else part_logits.sum() * 0
        return {
            "loss_vhi_interaction": F.binary_cross_entropy_with_logits(inter, labels),
            "loss_vhi_interactiveness": F.binary_cross_entropy_with_logits(interactive, labels.any(1).float()),
            "loss_vhi_part": part_loss,
        }

    @torch.no_grad()
    def predict(self, images: list[Tensor], targets: list[dict] | None = None) -> list[dict]:
        original_sizes = [tuple(im.shape[-2:]) for im in images]
        image_list, t_targets = self._transform(images, targets, full=False)
        features = self.detector.features(image_list.tensors)
        detections = self._detect(image_list, features)
        sizes = image_list.image_sizes
        results = [dict(d) for d in detections]
        detected = self.predict_pairs(features, sizes, self._detected_boxes(detections))
        for r, pairs in zip(results, detected, strict=True):
            r["vhi"] = pairs
        if t_targets is not None:
            gt_sets = self._gt_boxes(t_targets)
            for r, pairs in zip(results, self.predict_pairs(features, sizes, gt_sets), strict=True):
                r["vhi_gt"] = pairs
        vhi = [{k: r.pop(k) for k in ("vhi", "vhi_gt") if k in r} for r in results]
        results = self.detector.transform.postprocess(results, sizes, original_sizes)
        for r, v, size, orig in zip(results, vhi, sizes, original_sizes, strict=True):
            for pairs in v.values():
                pairs["person_boxes"] = resize_boxes(pairs["person_boxes"], size, orig)
                pairs["vehicle_boxes"] = resize_boxes(pairs["vehicle_boxes"], size, orig)
            r.update(v)
        return results

    def predict_pairs(self, features, image_sizes, boxes: list[dict]) -> list[dict[str, Tensor]]:
        """Scored pairs of each image: ``person_boxes``, ``vehicle_boxes`` (P, 4) (resized-image pixels),
        ``scores`` (P, C) final scores, ``interaction`` (P, C) probabilities, ``interactiveness`` (P,),
        ``parts`` (P,) predicted part index, ``part_scores`` (P,), ``person_index``, ``vehicle_index``
        (P,) into the detections (``vhi``) or the target's instances (``vhi_gt``)."""
        boxes = [self._cap(b) for b in boxes]
        per_box = self._box_features(features, image_sizes, boxes)
        out = []
        for b, f in zip(boxes, per_box, strict=True):
            pi, vi = build_pairs(b["person_scores"], b["vehicle_scores"], self.max_people, self.max_vehicles)
            lg = self._pair_logits(b, f, pi, vi)
            inter = lg["interaction"].sigmoid()
            interactive = lg["interactiveness"].sigmoid()
            part_prob = lg["part"].softmax(1)
            scores = inter * (interactive * b["person_scores"][pi] * b["vehicle_scores"][vi])[:, None]
            out.append(
                {
                    "person_boxes": b["person_boxes"][pi],
                    "vehicle_boxes": b["vehicle_boxes"][vi],
                    "scores": scores,
                    "interaction": inter,
                    "interactiveness": interactive,
                    "parts": part_prob.argmax(1),
                    "part_scores": part_prob.max(1).values,
                    "person_index": b["person_index"][pi],
                    "vehicle_index": b["vehicle_index"][vi],
                }
            )
        return out


def _is_vehicle(labels: Tensor) -> Tensor:
    return (labels == VEHICLE_LABELS[0]) | (labels == VEHICLE_LABELS[1])


def _concat_boxes(a: dict[str, Tensor], b: dict[str, Tensor]) -> dict[str, Tensor]:
    return {k: torch.cat([a[k], b[k]]) for k in a}


@contextlib.contextmanager
def _eval_mode(*modules: nn.Module):
    modes = [m.training for m in modules]
    try:
        for m in modules:
            m.eval()
        yield
    finally:
        for m, mode in zip(modules, modes, strict=True):
            m.train(mode)


def describe_pairs(
    pairs: dict[str, Tensor],
    score_thresh: float = 0.0,
    labels: Sequence[str] = INTERACTION_LABELS,
    parts: Sequence[str] = MOVABLE_PARTS,
) -> list[dict]:
    """The VHI description of each pair whose top score reaches ``score_thresh``, best first:
    ``{"person_box", "vehicle_box", "interaction", "part", "score", "person", "vehicle", "text"}`` (boxes
    ``[x0, y0, x1, y1]`` as in ``pairs``; ``person``/``vehicle`` their indices in the detections or GT
    instances), text e.g. "person 2 get_out door_fl of vehicle 5"."""
    if len(pairs["scores"]) == 0:
        return []
    top, cls = pairs["scores"].max(1)
    out = []
    for k in torch.argsort(-top, stable=True).tolist():
        if top[k] < score_thresh:
            break
        person, vehicle = int(pairs["person_index"][k]), int(pairs["vehicle_index"][k])
        inter, part = labels[int(cls[k])], parts[int(pairs["parts"][k])]
        out.append(
            {
                "person_box": [float(v) for v in pairs["person_boxes"][k]],
                "vehicle_box": [float(v) for v in pairs["vehicle_boxes"][k]],
                "person": person,
                "vehicle": vehicle,
                "interaction": inter,
                "part": part,
                "score": float(top[k]),
                "text": f"person {person} {inter} {part} of vehicle {vehicle}",
            }
        )
    return out
