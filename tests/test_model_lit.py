"""VUSLitModule: composed from the real Hydra configs, fits a few steps, logs every loss term, the LR,
validation metrics and TensorBoard images, reloads from its checkpoint; the LR schedule of the paper."""

from __future__ import annotations

import warnings

import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from lightning.pytorch.loggers import TensorBoardLogger

from vusnet.lit import VUSLitModule
from vusnet.models import LOSS_NAMES
from vusnet.models.toy import toy_batch
from vusnet.paths import CONF_DIR

TINY = [
    "model.model.backbone=resnet18",
    "model.model.min_size=96",
    "model.model.max_size=128",
    "model.model.rpn_post_nms_top_n_train=200",
    "model.model.box_batch_size_per_image=64",
    "model.warmup_iters=2",
    "model.train_image_every_n_steps=1",
    "model.val_images=1",
]


def compose_model(name: str, overrides=()):
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        return compose(f"model/{name}", overrides=list(overrides)).model


@pytest.mark.parametrize("name", ["vus", "vus_light", "maskrcnn"])
def test_configs_compose(name):
    cfg = compose_model(name)
    assert cfg._target_ == "vusnet.lit.VUSLitModule" and cfg.model._target_ == "vusnet.models.VUSMaskRCNN"
    assert (cfg.lr, cfg.momentum, cfg.weight_decay, cfg.lr_step_epochs, cfg.lr_gamma) == (0.002, 0.9, 1e-4, 5, 0.1)
    assert cfg.model.weights is None and cfg.model.main_weights is None  # nothing is downloaded
    if name == "vus":
        assert (cfg.model.backbone, cfg.model.backbones, cfg.model.fusion) == ("resnet50", "two_frozen", "concat")
        assert (cfg.model.min_size, cfg.model.max_size) == (800, 1333)


def test_head_balance_options_are_off_in_the_model_configs():
    """The extra uncommon-car RoIs and the loss weights are opt-in (``model.model.uncommon_rois=4`` ...): the
    paper's configs and the CPU default keep torchvision's sampling and the plain sum (the class defaults)."""
    import inspect

    from vusnet.models import VUSMaskRCNN

    defaults = {k: v.default for k, v in inspect.signature(VUSMaskRCNN).parameters.items()}
    keys = ("uncommon_rois", "part_loss_weight", "state_loss_weight", "state_pos_weight")
    assert [defaults[k] for k in keys] == [0, 1.0, 1.0, 1.0]
    for name in ("vus", "vus_light", "vus_cpu"):
        cfg = compose_model(name).model
        assert [cfg.get(k, defaults[k]) for k in keys] == [0, 1.0, 1.0, 1.0], name
    # The configs list the options, so a plain override sets them (no ``+``).
    on = compose_model("vus_cpu", ["model.model.uncommon_rois=4", "model.model.state_pos_weight=4.0"]).model
    assert (on.uncommon_rois, on.state_pos_weight) == (4, 4.0)


def test_only_the_cpu_default_caps_the_multi_task_rois():
    """``mask_rois_per_image``: 16 in the CPU default (a speed setting), every positive (0, the paper and
    the class default) in the paper's configs and in the VHI model and detector stage, whose figures were
    measured that way."""
    import inspect

    from vusnet.models import VUSMaskRCNN

    assert inspect.signature(VUSMaskRCNN).parameters["mask_rois_per_image"].default == 0
    assert [compose_model(n).model.mask_rois_per_image for n in ("vus", "vus_light", "vus_cpu", "vhi")] == [0, 0, 16, 0]
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        stage = compose("train", overrides=["experiment=vhi_detector"])
        default = compose("train")
    assert stage.model.model.mask_rois_per_image == 0 and default.model.model.mask_rois_per_image == 16


def _loader(n_batches: int):
    images, targets = toy_batch(2 * n_batches)
    data = list(zip(images, targets, strict=True))
    return torch.utils.data.DataLoader(data, batch_size=2, collate_fn=lambda b: tuple(zip(*b, strict=True)))


@pytest.mark.slow
def test_fit_logs_losses_metrics_images_and_reloads(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = instantiate(compose_model("vus_light", TINY))
        logger = TensorBoardLogger(tmp_path, name="tb")
        trainer = L.Trainer(
            max_steps=2,
            limit_val_batches=1,
            num_sanity_val_steps=0,
            logger=logger,
            default_root_dir=tmp_path,
            enable_progress_bar=False,
            accelerator="cpu",
            enable_model_summary=False,
            log_every_n_steps=1,
        )
        trainer.fit(module, train_dataloaders=_loader(2), val_dataloaders=_loader(1))
    logged = trainer.logged_metrics
    for k in LOSS_NAMES:
        assert f"train/{k}_step" in logged or f"train/{k}" in logged, k
    assert "train/lr" in logged and "train/loss_step" in logged
    for k in (
        "val/bbox_map",
        "val/segm_map",
        "val/part_map",
        "val/state_match",
        "val/bbox_max_iou",
        "val/segm_max_iou",
        "val/bbox_map_car_uncommon",
        "val/segm_map_car_uncommon",
        "val/gtbox_part_iou",
        "val/gtbox_state_f1",
    ):
        assert k in logged, k
    assert module.val_metrics["val/state_recall"] >= 0
    # The heads also ran on the GT boxes: the toy car's part is its left half, so the whole car scores 1/2.
    assert module.val_metrics["val/gtbox_part_iou_whole_car"] == pytest.approx(0.5)
    assert 0.0 <= module.val_metrics["val/gtbox_part_iou"] <= 1.0
    assert "val/gtbox_uncommon_auc" in module.val_metrics  # the box classifier on the GT boxes
    # Frozen backbones stayed frozen through Lightning's train()/eval() switches.
    assert not module.model.backbone.main.training

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ev = EventAccumulator(str(logger.log_dir))
    ev.Reload()
    tags = ev.Tags()["images"]
    assert any(t.startswith("train_samples/") for t in tags) and any(t.startswith("val_predictions/") for t in tags)

    ckpt = tmp_path / "last.ckpt"
    trainer.save_checkpoint(ckpt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        again = VUSLitModule.load_from_checkpoint(ckpt)  # rebuilt from the stored config alone
    module.eval()
    again.eval()
    images, _ = toy_batch(1)
    with torch.no_grad():
        a, b = module(images), again(images)
    assert torch.equal(a[0]["boxes"], b[0]["boxes"]) and torch.equal(a[0]["states"], b[0]["states"])


def test_lr_schedule_warmup_then_step_decay():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = VUSLitModule(
            dict(backbone="resnet18", backbones="single_frozen", min_size=64, max_size=64),
            warmup_iters=4,
            warmup_factor=0.25,
            lr_step_epochs=2,
        )
    [opt], scheds = module.configure_optimizers()
    warm, decay = scheds[0]["scheduler"], scheds[1]["scheduler"]
    assert scheds[0]["interval"] == "step" and scheds[1]["interval"] == "epoch"
    lrs = []
    for _epoch in range(5):
        for _ in range(3):  # 3 iterations per epoch
            lrs.append(opt.param_groups[0]["lr"])
            opt.step()
            warm.step()
        decay.step()
    assert lrs[0] == pytest.approx(0.002 * 0.25)
    assert lrs[2] == pytest.approx(0.002 * (0.25 + 0.75 * 2 / 4))
    assert lrs[4] == pytest.approx(0.002)  # warm-up done after 4 iterations
    assert lrs[6] == pytest.approx(0.0002)  # epoch 2: x0.1
    assert lrs[12] == pytest.approx(0.00002)  # epoch 4: x0.01
    assert opt.param_groups[0]["weight_decay"] == 1e-4 and opt.param_groups[0]["momentum"] == 0.9
    assert all(p.requires_grad for g in opt.param_groups for p in g["params"])


def test_adamw_keeps_the_schedule_and_unknown_optimizers_are_refused():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = VUSLitModule(
            dict(backbone="resnet18", backbones="single_frozen", min_size=64, max_size=64),
            optimizer="adamw",
            lr=5e-4,
            warmup_iters=2,
            warmup_factor=0.5,
            lr_milestones=[1],
        )
        [opt], scheds = module.configure_optimizers()
        assert isinstance(opt, torch.optim.AdamW) and opt.param_groups[0]["weight_decay"] == 1e-4
        assert opt.param_groups[0]["lr"] == pytest.approx(2.5e-4)  # warm-up applies as with SGD
        opt.step()
        scheds[0]["scheduler"].step()
        opt.step()
        scheds[0]["scheduler"].step()
        scheds[1]["scheduler"].step()
        assert opt.param_groups[0]["lr"] == pytest.approx(5e-5)  # the milestone's x0.1
        assert compose_model("vus_cpu", ["model.optimizer=adamw"]).optimizer == "adamw"
        with pytest.raises(ValueError, match="model.optimizer: expected one of"):
            VUSLitModule(dict(backbone="resnet18", backbones="single_frozen"), optimizer="adam")


def test_hyperparameters_from_hydra_load_with_weights_only(tmp_path):
    """Hydra hands ListConfig/DictConfig values; checkpoints must still load with weights_only=True."""
    cfg = compose_model(
        "vus_cpu",
        [
            "model.model.backbone=mobilenet_v3",
            "model.model.min_size=64",
            "model.model.max_size=64",
            "model.lr_milestones=[1,2]",
        ],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = instantiate(cfg)
    path = tmp_path / "hparams.ckpt"
    torch.save({"hyper_parameters": dict(module.hparams)}, path)
    loaded = torch.load(path, weights_only=True)["hyper_parameters"]
    assert loaded["lr_milestones"] == [1, 2] and loaded["model"]["backbone"] == "mobilenet_v3"
