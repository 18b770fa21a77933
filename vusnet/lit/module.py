"""LightningModule of the VUS network: SGD with the paper's schedule, the 7 loss terms, evaluation and
TensorBoard images.

Batch contract (from the DataModule): ``(images, targets)`` or ``{"images": ..., "targets": ...}`` with
``images`` a list of (3, H, W) float tensors in [0, 1] and ``targets`` a list of dicts (``boxes`` (N, 4)
float32 xyxy pixels, ``labels`` (N,) int64, ``masks`` / ``part_masks`` (N, H, W) uint8, ``states``
(N, 12) float32, ``image_id`` int).
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Mapping, Sequence
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import nn

from datamodules.datamodule import EVAL_PADDING
from vusnet.metrics import VUSEvaluator
from vusnet.models import VUSMaskRCNN
from vusnet.visualize import draw_prediction, draw_target

log = logging.getLogger(__name__)


def rng_states() -> dict:
    """The global random states a training step draws from (torch CPU/CUDA, numpy, Python), as tensors and
    plain values (checkpoints load with ``weights_only``)."""
    import random

    name, keys, pos, has_gauss, gauss = np.random.get_state()
    states = {
        "torch": torch.get_rng_state(),
        "python": list(random.getstate()),
        "numpy": [name, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss)],
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def set_rng_states(states: dict) -> None:
    import random

    torch.set_rng_state(states["torch"])
    name, keys, pos, has_gauss, gauss = states["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    random.setstate(tuple(states["python"]))
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


def _plain(cfg: Any) -> Any:
    """OmegaConf containers -> plain Python (for hparams and kwargs)."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(cfg, DictConfig | ListConfig):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        pass
    return cfg


def _build(spec: Any, default_cls: type):
    """An object from an instance, a Hydra-style dict with ``_target_``, or plain kwargs of ``default_cls``."""
    if spec is None or not isinstance(spec, Mapping):
        return spec
    spec = dict(_plain(spec))
    if "_target_" in spec:
        from hydra.utils import instantiate

        return instantiate(spec)
    return default_cls(**spec)


#: The optimisers ``VUSLitModule(optimizer=...)`` builds.
OPTIMIZERS = ("sgd", "adamw")


class VUSLitModule(L.LightningModule):
    """Trains and evaluates the VUS network (or any torchvision-style detector with the same outputs).

    Args:
        model: the network, or its config (a dict of ``VUSMaskRCNN`` kwargs, or a Hydra dict with
            ``_target_``). A config is stored in the checkpoint's hyperparameters, so
            ``VUSLitModule.load_from_checkpoint(path)`` rebuilds the network without other input.
        optimizer: ``sgd`` (the paper) or ``adamw`` (``momentum`` unused; a backbone trained from random
            weights in a short run learns faster with it, at a lower ``lr`` such as 5e-4).
        lr, momentum, weight_decay: of the optimiser (the paper's SGD: 0.002, 0.9, 1e-4; momentum: SGD only).
        lr_step_epochs, lr_gamma: LR x ``lr_gamma`` every ``lr_step_epochs`` epochs (the paper: 0.1 every 5).
        lr_milestones: epochs at which the LR drops instead (the authors' release: [8, 11] of 13 epochs).
        warmup_iters, warmup_factor: linear warm-up over the first iterations from ``lr * warmup_factor``
            (the release: 1000 iterations).
        evaluator: a ``VUSEvaluator``, its kwargs or a Hydra dict; validation and test each use a copy.
        train_images, train_image_every_n_steps: GT overlays of that many training samples, logged every
            that many steps (0 disables).
        val_images, vis_score_thresh: prediction overlays of the first ``val_images`` validation images
            (a fixed set: the validation loader is not shuffled), detections above ``vis_score_thresh``.
        grad_clip_norm: clip the gradients' global L2 norm to this value (None: no clipping; training a
            backbone from scratch needs it, the paper's fine-tuning does not). The trainer's own
            ``gradient_clip_val``, when set, takes precedence.
        gt_box_heads: validation and test also run the part and state heads on the ground-truth boxes
            (``VUSMaskRCNN.heads_on_boxes``; the evaluator's ``gtbox_*`` metrics), which tells whether those
            heads learn while the detector is still weak. Costs one more backbone pass per eval batch.
    """

    def __init__(
        self,
        model: nn.Module | Mapping,
        lr: float = 0.002,
        optimizer: str = "sgd",
        momentum: float = 0.9,
        weight_decay: float = 1e-4,
        lr_step_epochs: int = 5,
        lr_gamma: float = 0.1,
        lr_milestones: Sequence[int] | None = None,
        warmup_iters: int = 1000,
        warmup_factor: float = 0.001,
        evaluator: VUSEvaluator | Mapping | None = None,
        train_images: int = 2,
        train_image_every_n_steps: int = 100,
        val_images: int = 4,
        vis_score_thresh: float = 0.5,
        grad_clip_norm: float | None = None,
        gt_box_heads: bool = True,
    ):
        super().__init__()
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"model.optimizer: expected one of {OPTIMIZERS}, got {optimizer!r}")
        model_cfg = _plain(model) if isinstance(model, Mapping) else None
        eval_cfg = _plain(evaluator) if isinstance(evaluator, Mapping) else None
        self.save_hyperparameters(ignore=["model", "evaluator"])
        # Plain Python values only (Hydra passes ListConfig/DictConfig): checkpoints must load with
        # torch.load(weights_only=True), as Lightning's test/resume does.
        for key in list(self.hparams):
            self.hparams[key] = _plain(self.hparams[key])
        self.hparams["model"] = model_cfg  # None when an instance was passed (then pass it again to load)
        self.hparams["evaluator"] = eval_cfg
        self.model = _build(model, VUSMaskRCNN)
        evaluator = _build(evaluator, VUSEvaluator) if evaluator is not None else VUSEvaluator()
        self.val_evaluator = copy.deepcopy(evaluator)
        self.test_evaluator = copy.deepcopy(evaluator)
        #: Last computed metrics (flat keys with the stage prefix), for the eval entry point.
        self.val_metrics: dict[str, float] = {}
        self.test_metrics: dict[str, float] = {}

    # ------------------------------------------------------------------------------------- helpers
    @staticmethod
    def unpack(batch) -> tuple[list[torch.Tensor], list[dict] | None]:
        if isinstance(batch, Mapping):
            images, targets = batch["images"], batch.get("targets")
        else:
            images, targets = batch[0], (batch[1] if len(batch) > 1 else None)
        if isinstance(images, torch.Tensor):
            images = list(images.unbind(0))
        return list(images), None if targets is None else list(targets)

    def forward(self, images: list[torch.Tensor]) -> list[dict]:
        return self.model(images)

    def _tensorboard(self):
        logger = self.logger
        if logger is None or not hasattr(logger, "experiment") or not hasattr(logger.experiment, "add_image"):
            return None
        return logger.experiment

    def _log_images(self, tag: str, images: list[np.ndarray]) -> None:
        tb = self._tensorboard()
        if tb is None or not images or self.global_rank != 0:
            return
        for i, img in enumerate(images):
            tb.add_image(f"{tag}/{i}", img, self.global_step, dataformats="HWC")

    # ------------------------------------------------------------------------------------- training
    def _log_sample_stats(self, targets: list[dict]) -> None:
        """Sum the data side's per-sample counts (skipped samples by reason, edit outcomes) per epoch."""
        totals: dict[str, float] = {}
        for t in targets:
            for k, v in (t.pop("sample_stats", None) or {}).items():
                totals[k] = totals.get(k, 0.0) + float(v)
        for k, v in totals.items():
            self.log(f"data/{k}", v, on_step=False, on_epoch=True, reduce_fx="sum", batch_size=len(targets))

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        images, targets = self.unpack(batch)
        self._log_sample_stats(targets)
        losses = self.model(images, targets)
        loss = sum(losses.values())
        bs = len(images)
        for k, v in losses.items():
            self.log(f"train/{k}", v.detach(), on_step=True, on_epoch=True, batch_size=bs)
        self.log("train/loss", loss.detach(), on_step=True, on_epoch=True, prog_bar=True, batch_size=bs)
        self.log(
            "train/lr", self.trainer.optimizers[0].param_groups[0]["lr"], on_step=True, on_epoch=False, batch_size=bs
        )
        every = self.hparams.train_image_every_n_steps
        if self.hparams.train_images and every and self.global_step % every == 0 and self._tensorboard():
            n = self.hparams.train_images
            self._log_images(
                "train_samples", [draw_target(im, t) for im, t in zip(images[:n], targets[:n], strict=True)]
            )
        return loss

    # ------------------------------------------------------------------------------------- resuming
    # Checkpoints carry the global random states (RoI sampling draws from torch's), restored when the fit
    # resumes, after the dataloaders are set up: the steps after a resume draw what an uninterrupted run
    # would have drawn.
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["rng_states"] = rng_states()

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self._rng_states_to_restore = checkpoint.get("rng_states")

    def on_train_start(self) -> None:
        states = getattr(self, "_rng_states_to_restore", None)
        if states is not None:
            set_rng_states(states)
            self._rng_states_to_restore = None

    # ----------------------------------------------------------------------------------- evaluation
    def _eval_step(self, batch, batch_idx: int, evaluator: VUSEvaluator, stage: str) -> None:
        images, targets = self.unpack(batch)
        on_boxes = None
        if (
            self.hparams.get("gt_box_heads", True)
            and targets is not None
            and hasattr(self.model, "detect_and_heads_on_boxes")
        ):
            # one backbone pass for the detections and for the heads on the GT boxes
            preds, on_boxes = self.model.detect_and_heads_on_boxes(images, [t["boxes"] for t in targets])
        else:
            preds = self.model(images)
        preds_cpu = [{k: v.detach().cpu() for k, v in p.items()} for p in preds]
        if on_boxes is not None:
            for p, extra in zip(preds_cpu, on_boxes, strict=True):
                p.update({f"gt_box_{k}": v.detach().cpu() for k, v in extra.items()})
        targets_cpu = [
            {k: (v.detach().cpu() if isinstance(v, torch.Tensor) else v) for k, v in t.items()} for t in targets
        ]
        # Padding that keeps DDP ranks in step (datamodules.datamodule.ShardSampler) is not evaluated.
        real = [i for i, t in enumerate(targets_cpu) if not t.get(EVAL_PADDING, False)]
        evaluator.update([preds_cpu[i] for i in real], [targets_cpu[i] for i in real])
        if stage == "val" and batch_idx == 0 and self.hparams.val_images and not self.trainer.sanity_checking:
            n = self.hparams.val_images
            thr = self.hparams.vis_score_thresh
            self._log_images(
                "val_predictions",
                [draw_prediction(im, p, thr) for im, p in zip(images[:n], preds_cpu[:n], strict=True)],
            )

    def validation_step(self, batch, batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, self.val_evaluator, "val")

    def test_step(self, batch, batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, self.test_evaluator, "test")

    def _gather(self, evaluator: VUSEvaluator) -> None:
        """Merge the evaluators of all processes (DDP) into every rank's copy."""
        if self.trainer.world_size <= 1 or not torch.distributed.is_initialized():
            return
        states = [None] * self.trainer.world_size
        torch.distributed.all_gather_object(states, evaluator.state_dict())
        evaluator.reset()
        for s in states:
            evaluator.merge(s)

    def _end(self, evaluator: VUSEvaluator, stage: str) -> dict[str, float]:
        self._gather(evaluator)
        metrics = {f"{stage}/{k}": float(v) for k, v in evaluator.compute().items()}
        evaluator.reset()
        # Every rank holds the merged result, so no further reduction is needed.
        self.log_dict(metrics, sync_dist=False, rank_zero_only=False)
        return metrics

    def on_validation_epoch_start(self) -> None:
        self.val_evaluator.reset()

    def on_test_epoch_start(self) -> None:
        self.test_evaluator.reset()

    def on_validation_epoch_end(self) -> None:
        self.val_metrics = self._end(self.val_evaluator, "val")

    def on_test_epoch_end(self) -> None:
        self.test_metrics = self._end(self.test_evaluator, "test")

    def predict_step(self, batch, batch_idx: int) -> list[dict]:
        images, _ = self.unpack(batch)
        return [{k: v.detach().cpu() for k, v in p.items()} for p in self.model(images)]

    # ------------------------------------------------------------------------------------ optimiser
    def configure_gradient_clipping(self, optimizer, gradient_clip_val=None, gradient_clip_algorithm=None):
        if gradient_clip_val is None and self.hparams.get("grad_clip_norm"):
            gradient_clip_val, gradient_clip_algorithm = float(self.hparams.grad_clip_norm), "norm"
        self.clip_gradients(
            optimizer, gradient_clip_val=gradient_clip_val, gradient_clip_algorithm=gradient_clip_algorithm
        )

    def param_groups(self) -> list[dict]:
        """The optimiser's parameter groups: one of every trainable parameter at ``lr``. A subclass gives
        a head its own group (a ``"lr"`` entry overrides ``lr``; :class:`~vusnet.lit.vhi.VHILitModule`)."""
        return [{"params": [p for p in self.model.parameters() if p.requires_grad]}]

    def configure_optimizers(self):
        hp = self.hparams
        if hp.optimizer == "adamw":
            opt = torch.optim.AdamW(self.param_groups(), lr=hp.lr, weight_decay=hp.weight_decay)
        else:
            opt = torch.optim.SGD(self.param_groups(), lr=hp.lr, momentum=hp.momentum, weight_decay=hp.weight_decay)
        if hp.lr_milestones:
            decay = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=list(hp.lr_milestones), gamma=hp.lr_gamma)
        else:
            decay = torch.optim.lr_scheduler.StepLR(opt, step_size=hp.lr_step_epochs, gamma=hp.lr_gamma)
        schedulers = [{"scheduler": decay, "interval": "epoch", "name": "lr_decay"}]
        if hp.warmup_iters > 0:
            # Chained with the epoch decay: each scheduler multiplies the LR by its own factor.
            warm = torch.optim.lr_scheduler.LinearLR(opt, start_factor=hp.warmup_factor, total_iters=hp.warmup_iters)
            schedulers.insert(0, {"scheduler": warm, "interval": "step", "name": "lr_warmup"})
        return [opt], schedulers
