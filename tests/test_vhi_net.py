"""The multi-stream VHI network and its LightningModule on a toy batch: losses by name in every stage and
pair source, a frozen detector stays frozen, predictions of detected and GT pairs, descriptions, a fit
that logs the VHI metrics and reloads from its checkpoint."""

from __future__ import annotations

import warnings

import lightning as L
import pytest
import torch

from augment.vocab import INTERACTION_LABELS, MOVABLE_PARTS
from vusnet.lit import VUSLitModule, lit_class_of
from vusnet.lit.vhi import VHILitModule
from vusnet.models.toy import toy_batch
from vusnet.models.vhi import VHI_LOSS_NAMES, VHINet, describe_pairs

H, W = 96, 128
DETECTOR = dict(
    backbone="mobilenet_v3",
    backbones="single_trainable",
    norm="bn",
    min_size=96,
    max_size=128,
    rpn_pre_nms_top_n_train=200,
    rpn_post_nms_top_n_train=100,
    rpn_pre_nms_top_n_test=100,
    rpn_post_nms_top_n_test=50,
    box_batch_size_per_image=32,
    rpn_batch_size_per_image=32,
    box_detections_per_img=20,
    box_score_thresh=0.0,
    keypoint_layers=(16, 16),
    person_head=True,
)
HEAD = dict(hidden=32, box_score_thresh=0.0)
GET_IN, DOOR_FL = INTERACTION_LABELS.index("get_in"), MOVABLE_PARTS.index("door_fl")


def vhi_batch(n: int = 2, seed: int = 0):
    """The toy batch (car, uncommon car, person) with the person's keypoints and "person 2 get_in door_fl
    of vehicle 1"."""
    images, targets = toy_batch(n, H, W, seed)
    for t in targets:
        kp = torch.zeros(3, 17, 3)
        kp[2, :, :2] = torch.linspace(4, 28, 17)[:, None]
        kp[2, :, 2] = 2
        t["keypoints"] = kp
        t["interactions"] = torch.tensor([[2, 1, GET_IN, DOOR_FL]])
    return images, targets


def net(**kw) -> VHINet:
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return VHINet(dict(DETECTOR), **{**HEAD, **kw})


@pytest.mark.parametrize("frozen,source", [(True, "gt"), (True, "detected"), (False, "detected")])
def test_losses_by_name_in_every_stage(frozen, source):
    model = net(freeze_detector=frozen, pairs_from=source).train()
    images, targets = vhi_batch()
    losses = model(images, targets)
    assert set(losses) == set(model.loss_names)
    assert set(VHI_LOSS_NAMES) <= set(losses)
    assert ("loss_keypoint" in losses) == (not frozen)
    assert all(torch.isfinite(v) and v.ndim == 0 for v in losses.values())
    sum(losses.values()).backward()
    assert model.interaction_head.weight.grad.abs().sum() > 0
    assert model.spatial_stream.fc[0].weight.grad.abs().sum() > 0
    detector_grads = [p.grad for p in model.detector.parameters()]
    if frozen:
        assert all(g is None for g in detector_grads)
        assert not model.detector.training  # BatchNorm statistics stay
    else:
        assert any(g is not None and g.abs().sum() > 0 for g in detector_grads)


def test_late_fusion_sums_one_head_per_stream():
    model = net(fusion="late", freeze_detector=True, pairs_from="gt").train()
    assert not hasattr(model, "fusion") and len(model.stream_heads) == 4
    images, targets = vhi_batch()
    losses = model(images, targets)
    assert set(losses) == set(VHI_LOSS_NAMES) and all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    assert all(h.weight.grad.abs().sum() > 0 for h in model.stream_heads)
    # The pair's logits are the sum of the streams' own logits: with the spatial head zeroed, its stream
    # no longer changes any output.
    model.eval()
    with torch.no_grad():
        model.stream_heads[3].weight.zero_()
        model.stream_heads[3].bias.zero_()
        a = model(images, targets)[0]["vhi_gt"]["interaction"]
        for p in model.spatial_stream.parameters():
            p.add_(1.0)
        b = model(images, targets)[0]["vhi_gt"]["interaction"]
    assert len(a) > 0 and torch.allclose(a, b)
    with pytest.raises(ValueError, match="fusion"):
        net(fusion="mean")


def test_baseline_without_vus_cues_and_config_errors():
    model = net(use_part_channel=False, use_vehicle_branch=False).train()
    assert model.spatial_stream.convs[0].in_channels == 2 and not hasattr(model, "branch_stream")
    images, targets = vhi_batch()
    assert set(model(images, targets)) == set(VHI_LOSS_NAMES)
    with pytest.raises(ValueError, match="pairs_from"):
        net(pairs_from="both")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError, match="part head"):
            VHINet({**DETECTOR, "part_head": False})


def test_predictions_of_detected_and_gt_pairs():
    model = net().eval()
    images, targets = vhi_batch()
    out = model(images, targets)
    assert len(out) == 2
    for o, t in zip(out, targets, strict=True):
        assert {"boxes", "labels", "scores", "masks", "keypoints", "vhi", "vhi_gt"} <= set(o)
        assert o["masks"].shape[-2:] == (H, W)  # detections in input-image pixels
        gt = o["vhi_gt"]
        # GT boxes: 1 person x 2 vehicles; the pair boxes are the targets' own.
        assert gt["scores"].shape == (2, len(INTERACTION_LABELS))
        assert torch.allclose(gt["person_boxes"], t["boxes"][[2, 2]])
        assert gt["person_index"].tolist() == [2, 2] and gt["vehicle_index"].tolist() == [0, 1]
        assert ((gt["scores"] >= 0) & (gt["scores"] <= gt["interaction"])).all()
        det = o["vhi"]
        n_people = int(((o["labels"] == 3) & (o["scores"] >= 0)).sum())
        assert len(det["scores"]) <= min(n_people, 15) * 15
        # Final score = interaction x interactiveness x person score x vehicle score.
        if len(det["scores"]):
            s_p = o["scores"][det["person_index"]]
            s_v = o["scores"][det["vehicle_index"]]
            expected = det["interaction"] * (det["interactiveness"] * s_p * s_v)[:, None]
            assert torch.allclose(det["scores"], expected, atol=1e-6)
    text = describe_pairs(out[0]["vhi_gt"])
    assert len(text) == 2 and text[0]["score"] >= text[1]["score"]
    assert text[0]["text"] == f"person 2 {text[0]['interaction']} {text[0]['part']} of vehicle {text[0]['vehicle']}"
    assert len(text[0]["person_box"]) == 4 and text[0]["interaction"] in INTERACTION_LABELS


def _loader(n_batches: int):
    images, targets = vhi_batch(2 * n_batches)
    data = list(zip(images, targets, strict=True))
    return torch.utils.data.DataLoader(data, batch_size=2, collate_fn=lambda b: tuple(zip(*b, strict=True)))


@pytest.mark.slow
def test_lit_module_fits_logs_vhi_metrics_and_reloads(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lit = VHILitModule(
            model=dict(DETECTOR),
            pairs_from="gt",
            vhi=HEAD,
            warmup_iters=0,
            train_image_every_n_steps=0,
            val_images=0,
        )
        trainer = L.Trainer(
            max_steps=2,
            limit_val_batches=1,
            num_sanity_val_steps=0,
            logger=False,
            enable_checkpointing=False,
            default_root_dir=tmp_path,
            enable_progress_bar=False,
            accelerator="cpu",
            enable_model_summary=False,
        )
        trainer.fit(lit, train_dataloaders=_loader(2), val_dataloaders=_loader(1))
        trainer.test(lit, dataloaders=_loader(1))
    for stage in ("val", "test"):
        metrics = lit.val_metrics if stage == "val" else lit.test_metrics
        for key in ("vhi_det_map", "vhi_desc_match", "vhi_desc_map", "vhi_gt_det_map", "person_bbox_map", "bbox_map"):
            assert f"{stage}/{key}" in metrics, key
        assert 0.0 <= metrics[f"{stage}/vhi_gt_det_map"] <= 1.0  # GT pairs exist: a number, not NaN
    # Detected pairs of the test (an untrained detector may find no person: then none).
    keys = {"image_id", "person_box", "vehicle_box", "interaction", "part", "score"}
    assert all(keys <= set(p) for p in lit.test_vhi_predictions)
    path = tmp_path / "vhi.ckpt"
    trainer.save_checkpoint(path)
    assert lit_class_of(path) is VHILitModule
    back = VHILitModule.load_from_checkpoint(str(path), map_location="cpu", weights_only=True)
    assert back.model.pairs_from == "gt" and back.hparams.vhi["hidden"] == 32
    for k, v in lit.state_dict().items():
        assert torch.equal(v, back.state_dict()[k]), k
    # A VUS checkpoint (no class key) reads as the VUS module.
    plain = tmp_path / "plain.ckpt"
    torch.save({"state_dict": {}}, plain)
    assert lit_class_of(plain) is VUSLitModule and lit_class_of(tmp_path / "missing.ckpt") is VUSLitModule


@pytest.mark.slow
def test_bench_vhi_net_times_the_head_at_15x15_pairs(tmp_path):
    from vusnet.bench.vhi_net import main

    out = tmp_path / "vhi_net.json"
    args = ["backbone=mobilenet_v3", "backbones=single_trainable", "width=128", "keypoint_layers=2x16"]
    result = main([*args, "hidden=16", "repeat=1", "warmup=0", f"out={out}"])
    assert result["pairs"] == 225 and result["detector_ms"] > 0 and result["vhi_head_ms"] > 0
    assert out.is_file()


def test_vhi_overlay_draws_skeletons_and_links():
    import numpy as np

    from augment.overlay import LINK_COLOUR
    from vusnet.visualize import draw_vhi_prediction

    image = torch.zeros(3, H, W)
    kp = torch.zeros(2, 17, 3)
    kp[0, :, 0], kp[0, :, 1], kp[0, :, 2] = torch.linspace(5, 25, 17), torch.linspace(5, 60, 17), 2
    pred = {
        "boxes": torch.tensor([[2.0, 2.0, 30.0, 70.0], [60.0, 20.0, 120.0, 80.0]]),
        "labels": torch.tensor([3, 2]),
        "scores": torch.tensor([0.9, 0.8]),
        "keypoints": kp,
        "vhi": {
            "person_boxes": torch.tensor([[2.0, 2.0, 30.0, 70.0]]),
            "vehicle_boxes": torch.tensor([[60.0, 20.0, 120.0, 80.0]]),
            "scores": torch.tensor([[0.1, 0.7, 0.0, 0.0, 0.0]]),
            "parts": torch.tensor([DOOR_FL]),
        },
    }
    with_link = draw_vhi_prediction(image, pred)
    assert with_link.shape == (H, W, 3) and with_link.dtype.name == "uint8"
    # The link is yellow between the centres (16, 36) and (90, 50); without the pair (below pair_thresh) none.
    yellow = np.asarray(LINK_COLOUR)
    assert (with_link[30:45, 20:80] == yellow).all(-1).sum() > 20
    no_link = draw_vhi_prediction(image, pred, pair_thresh=0.8)
    assert not (no_link == yellow).all(-1).any() and no_link[30:40, 10:20].any()  # the skeleton stays


def _lit(**kw) -> VHILitModule:
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return VHILitModule(model=dict(DETECTOR), pairs_from="gt", vhi=HEAD, lr=0.01, warmup_iters=0, **kw)


def test_head_has_its_own_learning_rate_and_gradient_clipping():
    lit = _lit(head_lr_mult=10.0, grad_clip_norm=1.0)
    opt = lit.configure_optimizers()[0][0]
    detector, head = opt.param_groups
    assert (detector["name"], head["name"]) == ("detector", "vhi_head")
    assert detector["lr"] == pytest.approx(0.01) and head["lr"] == pytest.approx(0.1)
    ids = {id(p) for g in opt.param_groups for p in g["params"]}
    trainable = [p for p in lit.model.parameters() if p.requires_grad]
    assert len(ids) == len(trainable) == sum(len(g["params"]) for g in opt.param_groups)  # each exactly once
    assert {id(p) for p in lit.model.interaction_head.parameters()} <= {id(p) for p in head["params"]}
    # Gradients of norm 100 on the detector and 0.5 on the head: per group, only the detector's are cut.
    for g, norm in ((detector, 100.0), (head, 0.5)):
        for p in g["params"]:
            p.grad = torch.ones_like(p)
        scale = norm / torch.sqrt(sum((p.grad**2).sum() for p in g["params"]))
        for p in g["params"]:
            p.grad *= scale
    lit.configure_gradient_clipping(opt)

    def norm(g):
        return float(torch.sqrt(sum((p.grad**2).sum() for p in g["params"])))

    # (float32 norms of millions of values agree to ~1e-3; one global norm would give the head 0.005)
    assert norm(detector) == pytest.approx(1.0, rel=1e-2) and norm(head) == pytest.approx(0.5, rel=1e-2)


def test_frozen_detector_leaves_one_group_and_bad_factor_is_refused():
    lit = _lit(freeze_detector=True, head_lr_mult=5.0)
    (head,) = lit.configure_optimizers()[0][0].param_groups
    assert head["name"] == "vhi_head" and head["lr"] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="head_lr_mult"):
        _lit(head_lr_mult=0.0)
