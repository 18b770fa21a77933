"""The multi-task VUS network (the paper, Sec. "Multi-Task Network for VUS Parsing").

Mask R-CNN built by composition from torchvision parts: a (two-)backbone FPN, torchvision's RPN, box head
and mask head, plus the dynamic-part mask channel and the state head (``VUSRoIHeads``). Loss (the paper's
multi-task loss): ``L = L^p_class + L^p_reg + L^r_class + L^r_box + L^r_mask + L^r_state + L^r_part``,
returned as ``loss_objectness, loss_rpn_box_reg, loss_classifier, loss_box_reg, loss_mask, loss_state,
loss_part``. With ``person_head`` the network also detects people (category 3) and their COCO-17
keypoints (torchvision's keypoint R-CNN heads and loss), adding ``loss_keypoint``.
"""

from __future__ import annotations

import logging
import warnings
from typing import cast

import torch
from torch import Tensor
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.generalized_rcnn import GeneralizedRCNN
from torchvision.models.detection.keypoint_rcnn import KeypointRCNNHeads, KeypointRCNNPredictor
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.detection.roi_heads import paste_masks_in_image
from torchvision.models.detection.rpn import RegionProposalNetwork, RPNHead
from torchvision.models.detection.transform import resize_boxes
from torchvision.ops import MultiScaleRoIAlign

from augment.vocab import CATEGORY_CAR, CATEGORY_CAR_UNCOMMON, CATEGORY_PERSON, NUM_STATES
from vusnet.models.backbones import build_backbones, num_fpn_levels, roi_feature_names
from vusnet.models.heads import STATE_HEADS, BoxBranchStateHead, CropPartStateHead, MaskBranchStateHead
from vusnet.models.init import backbone_state, load_matching, load_state_dict_file, to_network_keys
from vusnet.models.precision import compute_in_bf16_
from vusnet.models.roi_heads import IMAGE_KEY, VUSRoIHeads
from vusnet.models.transform import VUSTransform

log = logging.getLogger(__name__)

#: Loss names in the order of the paper's equation.
LOSS_NAMES = (
    "loss_objectness",
    "loss_rpn_box_reg",
    "loss_classifier",
    "loss_box_reg",
    "loss_mask",
    "loss_state",
    "loss_part",
)
#: The keypoint loss of ``person_head``.
KEYPOINT_LOSS = "loss_keypoint"
#: Per-instance target fields that follow their instance when :meth:`VUSMaskRCNN.prepare_targets` drops some.
INSTANCE_FIELDS = ("boxes", "labels", "masks", "part_masks", "states", "keypoints")


class FPNLevelsRPN(RegionProposalNetwork):
    """torchvision's RPN on the FPN levels of a features dict that may also hold the input batch
    (``IMAGE_KEY``, for a crop head): the RPN head runs on every entry it is given."""

    def forward(self, images, features: dict[str, Tensor], targets=None):
        levels = {k: v for k, v in features.items() if k != IMAGE_KEY}
        return super().forward(images, levels, targets)


class VUSMaskRCNN(GeneralizedRCNN):
    """Two-backbone multi-task Mask R-CNN: boxes, instance masks, dynamic-part masks, state vectors.

    Every argument is a plain keyword (Hydra's ``_target_: vusnet.models.VUSMaskRCNN`` maps a config
    onto it; the class works without any config).

    Args:
        backbone: main backbone (``resnet50`` the paper; ``resnet18``/``mobilenet_v3`` light variants).
        aux_backbone: auxiliary backbone name (default: same as ``backbone``).
        backbones: ``two_frozen`` (the paper) | ``single_frozen`` | ``single_trainable``.
        fusion: ``concat`` (512 channels, the authors' release) | ``concat_reduce`` | ``sum``.
        trainable_layers: trunk stages trained with ``single_trainable``.
        norm: ``frozen_bn`` | ``bn`` normalisation layers of the backbones.
        num_classes: box classes incl. background (3: background, car, car_uncommon).
        keep_labels: GT labels the network learns; other instances (e.g. person, 3) are dropped from the
            targets. ``None`` keeps every label (e.g. general detection pre-training on COCO).
        part_head: add the K+1-th, class-agnostic dynamic-part mask channel (L_part).
        state_head: ``mask_branch`` (the paper) | ``box_branch`` (the authors' release) | ``none``.
        num_states: length of the state vector (12, ``augment.vocab.STATE_ITEMS``).
        state_on: ``all`` positive RoIs or ``uncommon`` ones only contribute to L_state.
        part_pos_weight: positive-pixel weight of L_part's BCE (10 in the authors' code; 1 = plain mean).
        uncommon_rois, roi_jitter: RoIs per uncommon-state GT car added to the multi-task branch in training
            (its box and jittered copies; 0: none, the paper) and their side jitter (``VUSRoIHeads``).
        mask_rois_per_image: positive RoIs per image that train the multi-task branch at most, the GT
            instances taking turns (0: all, the paper; ``VUSRoIHeads``).
        part_loss_weight, state_loss_weight: factors of L_part and L_state (1: the paper's plain sum).
        state_pos_weight: weight of the set items in L_state's cross-entropy (1: the paper).
        crop_head: the part mask and the state vector come from a small CNN of their own on each RoI's
            crop of the input image (:class:`~vusnet.models.heads.CropPartStateHead`: the box grown by
            ``crop_context`` on each side, resampled to ``crop_size`` pixels, ``crop_width`` channels in
            its first stage), not from the FPN features of the mask branch; ``state_head`` then only says
            whether there is a state vector (``none``: no). ``crop_rois``: extra jittered training RoIs of
            each uncommon-state GT car for the crop head only; ``crop_memory`` / ``crop_memory_batch``: the
            crop head also trains on that many of its last crops of uncommon cars, kept in the network's
            buffers (``VUSRoIHeads``). Off: the paper's heads.
        person_head: also detect people: the person class (``CATEGORY_PERSON``, 3; ``num_classes`` grows to
            at least 4 and ``keep_labels`` gains it) and a COCO keypoint branch (torchvision's
            ``KeypointRCNNHeads`` + ``KeypointRCNNPredictor`` on 14x14 RoIAlign, ``keypointrcnn_loss``,
            visibility-aware). Person instances of the targets (with ``keypoints`` (N, K, 3)) become its
            targets instead of being dropped. Off: the network is exactly the VUS network.
        keypoint_layers: channels of the keypoint head's 3x3 convs (torchvision: eight of 512).
        num_keypoints: keypoints per person (COCO: 17).
        mixed_precision: ``off`` | ``bf16`` | ``auto``: compute the backbone, the RPN's conv and the RoI
            heads in bfloat16 (``auto``: where the device does so natively), boxes and losses in float32
            (:mod:`vusnet.models.precision`). 1.6x faster per training step of ``model=vus_cpu`` on a
            CPU with AVX512-BF16.
        min_size, max_size: resize of the shorter/longer image side in pixels (torchvision's 800/1333
            defaults double the CPU cost of 512 px images, so configs set them explicitly).
        box_score_thresh, box_nms_thresh, box_detections_per_img: inference post-processing.
        rpn_*/box_batch_size_per_image: torchvision's sampling settings.
        weights: local file initialising the whole network where keys and shapes match (torchvision
            detection checkpoint or our Lightning checkpoint).
        main_weights, aux_weights: local files whose backbone initialises the main / auxiliary backbone
            (applied after ``weights``). ``aux_source``: which backbone of our own checkpoint to read for
            aux (``main`` for a single-backbone pre-training checkpoint).
        With no file given the network stays randomly initialised and a warning says so.

    Inputs: ``images`` list of (3, H, W) float in [0, 1] or uint8; ``targets`` (training) list of dicts with
    ``boxes`` (N, 4) float32 xyxy pixels, ``labels`` (N,) int64, ``masks`` (N, H, W) uint8,
    ``part_masks`` (N, H, W) uint8 (with ``part_head``), ``states`` (N, 12) float32 (with a state head).

    Outputs: training: dict of the loss terms above. Inference: per image ``boxes`` (n, 4) xyxy pixels
    of the input image, ``labels`` (n,), ``scores`` (n,), ``masks`` (n, 1, H, W) and ``part_masks``
    (n, 1, H, W) probabilities in [0, 1], ``states`` (n, 12) probabilities.
    """

    def __init__(
        self,
        backbone: str = "resnet50",
        backbones: str = "two_frozen",
        fusion: str = "concat",
        aux_backbone: str | None = None,
        trainable_layers: int = 3,
        norm: str = "frozen_bn",
        num_classes: int = 3,
        keep_labels: tuple[int, ...] | list[int] | None = (CATEGORY_CAR, CATEGORY_CAR_UNCOMMON),
        part_head: bool = True,
        state_head: str = "mask_branch",
        num_states: int = NUM_STATES,
        state_on: str = "all",
        part_pos_weight: float = 10.0,
        uncommon_rois: int = 0,
        roi_jitter: float = 0.1,
        mask_rois_per_image: int = 0,
        part_loss_weight: float = 1.0,
        state_loss_weight: float = 1.0,
        state_pos_weight: float = 1.0,
        crop_head: bool = False,
        crop_width: int = 16,
        crop_size: int = 64,
        crop_context: float = 0.1,
        crop_rois: int = 0,
        crop_memory: int = 0,
        crop_memory_batch: int = 64,
        uncommon_label: int = CATEGORY_CAR_UNCOMMON,
        min_size: int = 800,
        max_size: int = 1333,
        image_mean: tuple[float, float, float] = (0.485, 0.456, 0.406),
        image_std: tuple[float, float, float] = (0.229, 0.224, 0.225),
        rpn_pre_nms_top_n_train: int = 2000,
        rpn_pre_nms_top_n_test: int = 1000,
        rpn_post_nms_top_n_train: int = 2000,
        rpn_post_nms_top_n_test: int = 1000,
        rpn_batch_size_per_image: int = 256,
        box_batch_size_per_image: int = 512,
        box_score_thresh: float = 0.05,
        box_nms_thresh: float = 0.5,
        box_detections_per_img: int = 100,
        weights: str | None = None,
        main_weights: str | None = None,
        aux_weights: str | None = None,
        aux_source: str = "aux",
        person_head: bool = False,
        keypoint_layers: tuple[int, ...] | list[int] = (512,) * 8,
        num_keypoints: int = 17,
        mixed_precision: str = "off",
    ):
        if state_head not in STATE_HEADS:
            raise ValueError(f"model.state_head: expected one of {STATE_HEADS}, got {state_head!r}")
        if person_head:
            num_classes = max(int(num_classes), CATEGORY_PERSON + 1)
            if keep_labels is not None and CATEGORY_PERSON not in keep_labels:
                keep_labels = (*keep_labels, CATEGORY_PERSON)
        feats = build_backbones(backbone, backbones, fusion, aux_backbone, trainable_layers, norm)
        c = feats.out_channels
        levels = num_fpn_levels(backbone)
        roi_names = roi_feature_names(backbone)
        if levels == 5:  # ResNet-FPN: one anchor size per level (torchvision's Mask R-CNN)
            anchors = AnchorGenerator(((32,), (64,), (128,), (256,), (512,)), ((0.5, 1.0, 2.0),) * 5)
        else:  # MobileNetV3-FPN: all sizes on every level (torchvision's mobilenet detectors)
            anchors = AnchorGenerator(((32, 64, 128, 256, 512),) * levels, ((0.5, 1.0, 2.0),) * levels)
        rpn = FPNLevelsRPN(
            anchors,
            RPNHead(c, anchors.num_anchors_per_location()[0]),
            fg_iou_thresh=0.7,
            bg_iou_thresh=0.3,
            batch_size_per_image=rpn_batch_size_per_image,
            positive_fraction=0.5,
            pre_nms_top_n={"training": rpn_pre_nms_top_n_train, "testing": rpn_pre_nms_top_n_test},
            post_nms_top_n={"training": rpn_post_nms_top_n_train, "testing": rpn_post_nms_top_n_test},
            nms_thresh=0.7,
        )
        box_roi_pool = MultiScaleRoIAlign(roi_names, output_size=7, sampling_ratio=2)
        mask_roi_pool = MultiScaleRoIAlign(roi_names, output_size=14, sampling_ratio=2)
        mask_channels = num_classes + 1 if part_head and not crop_head else num_classes
        state_module, state_pool, state_source, crop = None, None, "mask_branch", None
        if crop_head:
            states = num_states if state_head != "none" else 0
            crop = CropPartStateHead(crop_width, crop_size, crop_context, 28, states, part=part_head)
        elif state_head == "mask_branch":
            state_module = MaskBranchStateHead(256, 14, num_states)
        elif state_head == "box_branch":
            state_module = BoxBranchStateHead(c, 7, 1024, num_states)
            state_pool = MultiScaleRoIAlign(roi_names, output_size=7, sampling_ratio=2)
            state_source = "box_branch"
        roi_heads = VUSRoIHeads(
            box_roi_pool,
            TwoMLPHead(c * 7 * 7, 1024),
            FastRCNNPredictor(1024, num_classes),
            0.5,  # fg_iou_thresh
            0.5,  # bg_iou_thresh
            box_batch_size_per_image,
            0.25,  # positive_fraction
            None,  # bbox_reg_weights
            box_score_thresh,
            box_nms_thresh,
            box_detections_per_img,
            mask_roi_pool=mask_roi_pool,
            mask_head=MaskRCNNHeads(c, [256, 256, 256, 256], 1),
            mask_predictor=MaskRCNNPredictor(256, 256, mask_channels),
            num_classes=num_classes,
            part_head=part_head,
            state_head=state_module,
            state_source=state_source,
            **self._keypoint_heads(person_head, roi_names, c, keypoint_layers, num_keypoints),
            state_roi_pool=state_pool,
            crop_head=crop,
            crop_rois=crop_rois,
            crop_memory=crop_memory,
            crop_memory_batch=crop_memory_batch,
            state_on=state_on,
            part_pos_weight=part_pos_weight,
            uncommon_rois=uncommon_rois,
            roi_jitter=roi_jitter,
            mask_rois_per_image=mask_rois_per_image,
            part_loss_weight=part_loss_weight,
            state_loss_weight=state_loss_weight,
            state_pos_weight=state_pos_weight,
            uncommon_label=uncommon_label,
        )
        transform = VUSTransform(min_size, max_size, list(image_mean), list(image_std))
        super().__init__(feats, rpn, roi_heads, transform)
        self.keep_labels = None if keep_labels is None else tuple(int(x) for x in keep_labels)
        self.part_head = part_head
        self.person_head = person_head
        self.state_head_kind = state_head
        self.num_states = num_states
        self._precision_hooks: list = []
        self.set_mixed_precision(mixed_precision)
        self.initialise(weights, main_weights, aux_weights, aux_source)

    def set_mixed_precision(self, mode: str) -> None:
        """Switch ``mixed_precision`` (``off`` | ``bf16`` | ``auto``) on the built network, e.g. ``off``
        before exporting a float32 graph."""
        for handle in self._precision_hooks:
            handle.remove()
        self._precision_hooks = compute_in_bf16_(self.bf16_modules(), mode)
        self.mixed_precision = mode

    def bf16_modules(self) -> list[torch.nn.Module]:
        """What ``mixed_precision`` computes in bfloat16: the convolutions and fully connected layers of
        the backbone, the RPN and the RoI heads; anchors, proposals, boxes and losses stay float32."""
        heads = self.roi_heads
        names = (
            "box_head",
            "mask_head",
            "mask_predictor",
            "state_head",
            "crop_head",
            "keypoint_head",
            "keypoint_predictor",
        )
        found = [getattr(heads, n, None) for n in names]
        return [self.backbone, self.rpn.head, *(m for m in found if m is not None)]

    @staticmethod
    def _keypoint_heads(person_head: bool, roi_names, channels: int, layers, num_keypoints: int) -> dict:
        """``VUSRoIHeads`` keywords of the person keypoint branch (empty without ``person_head``)."""
        if not person_head:
            return {}
        layers = tuple(int(x) for x in layers)
        return {
            "keypoint_roi_pool": MultiScaleRoIAlign(roi_names, output_size=14, sampling_ratio=2),
            "keypoint_head": KeypointRCNNHeads(channels, layers),
            "keypoint_predictor": KeypointRCNNPredictor(layers[-1], num_keypoints),
            "person_label": CATEGORY_PERSON,
        }

    @property
    def loss_names(self) -> tuple[str, ...]:
        """The loss terms this configuration returns in training."""
        names = [n for n in LOSS_NAMES if not (n == "loss_part" and not self.part_head)]
        names = [n for n in names if not (n == "loss_state" and self.state_head_kind == "none")]
        return (*names, KEYPOINT_LOSS) if self.person_head else tuple(names)

    @property
    def has_aux(self) -> bool:
        return hasattr(self.backbone, "aux")

    def initialise(self, weights=None, main_weights=None, aux_weights=None, aux_source: str = "aux") -> None:
        """Load local weight files (see the class docstring); warn when the network stays random."""
        if weights:
            load_matching(self, to_network_keys(load_state_dict_file(weights), self.has_aux), f"weights={weights}")
        if main_weights:
            sd = backbone_state(load_state_dict_file(main_weights), "main")
            load_matching(self.backbone.main, sd, f"main_weights={main_weights}")
        if aux_weights:
            if not self.has_aux:
                raise ValueError(
                    "model.aux_weights given but model.backbones is single_*: there is no auxiliary backbone"
                )
            sd = backbone_state(load_state_dict_file(aux_weights), aux_source)
            load_matching(self.backbone.aux, sd, f"aux_weights={aux_weights}")
        if not (weights or main_weights or aux_weights):
            msg = (
                "VUSMaskRCNN: no weights, main_weights or aux_weights file given; the network is randomly "
                "initialised (frozen random backbones give weak features: pre-train or pass local weights)"
            )
            log.warning(msg)
            warnings.warn(msg, stacklevel=3)

    def prepare_targets(self, targets: list[dict[str, Tensor]]) -> list[dict[str, Tensor]]:
        """Drop instances the network does not learn (labels outside ``keep_labels``, e.g. persons without
        ``person_head``) and degenerate boxes (zero width or height); check the keys the enabled heads
        need. ``interactions`` rows (``datamodules.sample.to_tensors``) are re-indexed to the kept instances
        (rows naming a dropped one are dropped)."""
        out = []
        need = ["boxes", "labels", "masks"] + (["part_masks"] if self.part_head else [])
        need += ["states"] if self.state_head_kind != "none" else []
        need += ["keypoints"] if self.person_head else []
        for i, t in enumerate(targets):
            missing = [k for k in need if k not in t]
            if missing:
                raise KeyError(f"targets[{i}] lacks {missing}; the enabled heads need {need}")
            boxes = t["boxes"]
            keep = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
            if self.keep_labels is not None:
                lab = t["labels"]
                keep &= sum((lab == c for c in self.keep_labels), start=lab.new_zeros(lab.shape, dtype=bool))
            n = len(boxes)
            t = {
                k: (v[keep] if isinstance(v, Tensor) and v.dim() > 0 and len(v) == n and k in INSTANCE_FIELDS else v)
                for k, v in t.items()
            }
            if "interactions" in t and not bool(keep.all()):
                t["interactions"] = reindex_interactions(t["interactions"], keep)
            out.append(t)
        return out

    def features(self, batch: Tensor) -> dict[str, Tensor]:
        """What the RPN and the RoI heads read of the normalised input ``batch`` (B, 3, H, W): the FPN
        levels, and with a crop head the batch itself under ``IMAGE_KEY`` (the RPN leaves it out)."""
        features = self.backbone(batch)
        if self.roi_heads.crop_head is None:
            return features
        return {**features, IMAGE_KEY: batch}

    def forward(self, images: list[Tensor], targets: list[dict[str, Tensor]] | None = None):
        """``GeneralizedRCNN.forward`` with the targets prepared (:meth:`prepare_targets`, which also
        drops degenerate boxes) and the heads given :meth:`features`."""
        if self.training and targets is None:
            raise ValueError("VUSMaskRCNN: targets are required in training mode")
        if targets is not None:
            targets = self.prepare_targets(targets)
        original = [cast(tuple[int, int], tuple(im.shape[-2:])) for im in images]
        batch, targets = self.transform(images, targets)
        features = self.features(batch.tensors)
        proposals, proposal_losses = self.rpn(batch, features, targets)
        detections, detector_losses = self.roi_heads(features, proposals, batch.image_sizes, targets)
        detections = self.transform.postprocess(detections, batch.image_sizes, original)
        if self.training:
            return {**detector_losses, **proposal_losses}
        return detections

    @torch.no_grad()
    def heads_on_boxes(self, images: list[Tensor], boxes: list[Tensor]) -> list[dict[str, Tensor]]:
        """The part and state heads on given boxes instead of detections (e.g. the ground-truth cars).

        This separates what the multi-task branch has learnt from what the detector finds: evaluated on
        the true boxes, a part head that learnt nothing scores no better than the whole car, and a state
        head that learnt nothing ranks open and closed items alike. ``images`` as for ``forward``,
        ``boxes`` per image (n_i, 4) xyxy in that image's pixels. Returns per image ``part_masks``
        (n_i, 1, H, W) probabilities pasted into the image (absent without a part head), ``states``
        (n_i, S) probabilities (absent without a state head) and ``uncommon`` (n_i,), the box classifier's
        ``P(car_uncommon) / (P(car) + P(car_uncommon))`` (absent without those two classes). Runs the
        backbone in eval mode.
        """
        return self.detect_and_heads_on_boxes(images, boxes, detect=False)[1]

    @torch.no_grad()
    def detect_and_heads_on_boxes(
        self, images: list[Tensor], boxes: list[Tensor], detect: bool = True
    ) -> tuple[list[dict[str, Tensor]] | None, list[dict[str, Tensor]]]:
        """Inference (what ``forward(images)`` returns in eval mode) and :meth:`heads_on_boxes` from one
        backbone pass: ``(detections, on_boxes)``; ``detect=False`` skips the detector (detections None).
        Evaluation runs both on every batch, and the backbone is most of the cost of either."""
        out: list[dict[str, Tensor]] = [{} for _ in images]
        counts = [len(b) for b in boxes]
        multi_task = self.part_head or self.roi_heads.has_states
        two_car_classes = self.roi_heads.num_classes > max(CATEGORY_CAR, self.roi_heads.uncommon_label)
        on_boxes = sum(counts) > 0 and (multi_task or two_car_classes)
        if not detect and not on_boxes:
            return None, out
        was_training = self.training
        self.eval()
        try:
            original = [cast(tuple[int, int], tuple(im.shape[-2:])) for im in images]
            batch, _ = self.transform(images)
            features = self.features(batch.tensors)
            detections = None
            if detect:
                proposals, _ = self.rpn(batch, features)
                found, _ = self.roi_heads(features, proposals, batch.image_sizes)
                detections = self.transform.postprocess(found, batch.image_sizes, original)
            if not on_boxes:
                return detections, out
            scaled = [resize_boxes(b.float(), o, s) for b, o, s in zip(boxes, original, batch.image_sizes, strict=True)]
            if two_car_classes:
                share = self.roi_heads.uncommon_share(features, scaled, batch.image_sizes, CATEGORY_CAR)
                for o, u in zip(out, share.split(counts), strict=True):
                    o["uncommon"] = u
            if not multi_task:
                return detections, out
            branch = self.roi_heads.mask_branch(features, scaled, batch.image_sizes)
            if branch["part_masks"] is not None:
                parts = branch["part_masks"][:, None].split(counts)
                for o, p, b, size in zip(out, parts, boxes, original, strict=True):
                    # float32 boxes and masks: under bf16 autocast, box pixels would round to 4-8 px
                    o["part_masks"] = paste_masks_in_image(p.float(), b.float(), size)
            if branch["states"] is not None:
                for o, st in zip(out, branch["states"].split(counts), strict=True):
                    o["states"] = st.float()
            return detections, out
        finally:
            self.train(was_training)


def reindex_interactions(rows: Tensor, keep: Tensor) -> Tensor:
    """``interactions`` rows ``[person, vehicle, label, part]`` after the instances where ``keep`` (N,) is
    False were dropped: indices renumbered, rows naming a dropped instance removed."""
    new_index = keep.long().cumsum(0) - 1
    rows = rows.reshape(-1, 4)
    valid = keep[rows[:, 0]] & keep[rows[:, 1]]
    rows = rows[valid].clone()
    rows[:, 0] = new_index[rows[:, 0]]
    rows[:, 1] = new_index[rows[:, 1]]
    return rows
