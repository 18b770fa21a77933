"""LightningModule of the VHI network (``model=vhi``): the VUS(+person) detector with the multi-stream VHI
head (``vusnet.models.vhi.VHINet``), its losses by name, VHI and person metrics next to the VUS ones.

Metrics (``<stage>/`` prefix): the VUS network's (``bbox_map``, ``segm_map``, ... of the detections,
``vusnet.metrics.VUSEvaluator``), ``person_bbox_map``, ``kp_map`` (``vusnet.metrics.vhi.PersonEvaluator``),
``vhi_det_map``, ``vhi_desc_match``, ``vhi_desc_map`` ... of the pairs of detected boxes and the same under
``vhi_gt_*`` for the pairs of the GT boxes (``vusnet.metrics.vhi.VHIEvaluator``). The test predictions of
detected pairs are kept in :attr:`VHILitModule.test_vhi_predictions` (``vusnet-eval`` writes them as
``vhi_predictions.json``).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from augment.vocab import INTERACTION_LABELS, MOVABLE_PARTS
from vusnet.lit import LIT_MODULE_KEY
from vusnet.lit.module import VUSLitModule, _plain
from vusnet.metrics.vhi import PersonEvaluator, VHIEvaluator
from vusnet.models.vhi import VHINet, describe_pairs
from vusnet.models.vhi_pairs import gt_pairs
from vusnet.visualize import draw_vhi_prediction

#: The two VHI settings (prediction key = metric prefix): pairs of detected boxes, pairs of GT boxes.
PAIR_SETTINGS = ("vhi", "vhi_gt")


def _cpu(x):
    if isinstance(x, torch.Tensor):
        return x.detach().cpu()
    if isinstance(x, Mapping):
        return {k: _cpu(v) for k, v in x.items()}
    return x


class VHILitModule(VUSLitModule):
    """Trains and evaluates :class:`~vusnet.models.vhi.VHINet`.

    Args:
        model: the detector (``VUSMaskRCNN`` kwargs or Hydra dict, as for :class:`VUSLitModule`; the VHI
            configs set ``person_head: true``). ``model.weights`` reads a VUS(+person) checkpoint.
        pairs_from: ``gt`` | ``detected``: where the training pairs come from (evaluation reports both).
        freeze_detector: train only the VHI head on a fixed detector, or the whole network end to end.
        vhi: further ``VHINet`` keywords (``max_people``, ``max_vehicles``, ``neg_per_pos``,
            ``use_part_channel``, ``use_vehicle_branch``, ``use_pose``, ``hidden``, ``box_score_thresh``, ...).
        vhi_evaluator: ``VHIEvaluator`` keywords (``iou_thresh``).
        predictions_score_thresh: detected pairs whose top score is below it are left out of
            :attr:`test_vhi_predictions` (the metrics rank every pair).
        head_lr_mult: the VHI head's learning rate is ``lr x head_lr_mult`` (its own SGD parameter group,
            same momentum, schedule and warm-up). End to end from scratch the detector's ``lr`` is set for
            a backbone; the head's streams and fusion layers, trained from random weights on a few hundred
            pairs, need a larger one.
        clip_per_group: clip the gradient norm of the detector and of the VHI head separately (each to
            ``grad_clip_norm``): with one global norm the detector's losses, large at the start, scale the
            head's gradients down with theirs.
        Other keywords: :class:`VUSLitModule` (optimiser, schedule, VUS evaluator, images).
    """

    def __init__(
        self,
        model,
        pairs_from: str = "detected",
        freeze_detector: bool = False,
        vhi: Mapping | None = None,
        vhi_evaluator: Mapping | None = None,
        predictions_score_thresh: float = 0.01,
        head_lr_mult: float = 1.0,
        clip_per_group: bool = True,
        **kwargs,
    ):
        if head_lr_mult <= 0:
            raise ValueError(f"model.head_lr_mult: expected a positive factor, got {head_lr_mult}")
        super().__init__(model=model, **kwargs)
        self.hparams["vhi"] = _plain(vhi) or {}
        self.hparams["vhi_evaluator"] = _plain(vhi_evaluator) or {}
        self.model = VHINet(self.model, freeze_detector=freeze_detector, pairs_from=pairs_from, **self.hparams.vhi)
        self.evaluators = {}
        for stage in ("val", "test"):
            self.evaluators[stage] = {
                name: VHIEvaluator(prefix=name, **self.hparams.vhi_evaluator) for name in PAIR_SETTINGS
            }
            self.evaluators[stage]["person"] = PersonEvaluator()
        #: Detected pairs of the last test run: ``{image_id, person_box, vehicle_box, interaction, part, score}``.
        self.test_vhi_predictions: list[dict] = []

    # ------------------------------------------------------------------------------------ optimiser
    def param_groups(self) -> list[dict]:
        """Two SGD groups: the detector's trainable parameters at ``lr`` (none when it is frozen) and the VHI
        head's at ``lr x head_lr_mult``."""
        head = [p for n, p in self.model.named_parameters() if p.requires_grad and not n.startswith("detector.")]
        detector = [p for p in self.model.detector.parameters() if p.requires_grad]
        groups = [{"params": detector, "name": "detector"}] if detector else []
        return [*groups, {"params": head, "name": "vhi_head", "lr": self.hparams.lr * self.hparams.head_lr_mult}]

    def configure_gradient_clipping(self, optimizer, gradient_clip_val=None, gradient_clip_algorithm=None):
        if gradient_clip_val is not None or not self.hparams.get("grad_clip_norm") or not self.hparams.clip_per_group:
            return super().configure_gradient_clipping(optimizer, gradient_clip_val, gradient_clip_algorithm)
        for group in optimizer.param_groups:
            torch.nn.utils.clip_grad_norm_(group["params"], float(self.hparams.grad_clip_norm))

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        super().on_save_checkpoint(checkpoint)
        checkpoint[LIT_MODULE_KEY] = f"{type(self).__module__}.{type(self).__qualname__}"

    # ----------------------------------------------------------------------------------- evaluation
    def _eval_step(self, batch, batch_idx: int, evaluator, stage: str) -> None:
        images, targets = self.unpack(batch)
        preds = self.model(images, targets)
        preds = [_cpu(p) for p in preds]
        targets = [_cpu(t) for t in targets]
        pairs = {name: [p.pop(name) for p in preds] for name in PAIR_SETTINGS}
        evaluator.update(preds, targets)
        gts = [gt_pairs(t) for t in targets]
        own = self.evaluators[stage]
        for name in PAIR_SETTINGS:
            own[name].process(pairs[name], gts)
        own["person"].process(preds, targets)
        if stage == "test":
            self._keep_predictions(pairs["vhi"], targets)
        if stage == "val" and batch_idx == 0 and self.hparams.val_images and not self.trainer.sanity_checking:
            n, thr = self.hparams.val_images, self.hparams.vis_score_thresh
            shown = [{**p, "vhi": v} for p, v in zip(preds[:n], pairs["vhi"][:n], strict=True)]
            self._log_images(
                "val_predictions", [draw_vhi_prediction(im, p, thr) for im, p in zip(images[:n], shown, strict=True)]
            )

    def _keep_predictions(self, pairs: list[dict], targets: list[dict]) -> None:
        thresh = self.hparams.predictions_score_thresh
        for p, t in zip(pairs, targets, strict=True):
            image_id = int(t.get("image_id", -1))
            for d in describe_pairs(p, thresh, INTERACTION_LABELS, MOVABLE_PARTS):
                self.test_vhi_predictions.append({"image_id": image_id, **d})

    def _reset(self, stage: str) -> None:
        for ev in self.evaluators[stage].values():
            ev.reset()
        if stage == "test":
            self.test_vhi_predictions = []

    def on_validation_epoch_start(self) -> None:
        super().on_validation_epoch_start()
        self._reset("val")

    def on_test_epoch_start(self) -> None:
        super().on_test_epoch_start()
        self._reset("test")

    def _end(self, evaluator, stage: str) -> dict[str, float]:
        metrics = {}
        for ev in self.evaluators[stage].values():
            self._gather(ev)
            metrics.update({f"{stage}/{k}": float(v) for k, v in ev.evaluate().items()})
            ev.reset()
        self.log_dict(metrics, sync_dist=False, rank_zero_only=False)
        return {**super()._end(evaluator, stage), **metrics}
