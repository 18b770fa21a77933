"""VUSMaskRCNN: every head trains, frozen backbones stay frozen, per-RoI targets follow proposals, the
transform handles part masks, initialisation from local files."""

from __future__ import annotations

import io
import warnings

import pytest
import torch
import torch.nn.functional as F
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.backbone_utils import resnet_fpn_backbone
from torchvision.ops import box_iou

import vusnet.models.roi_heads as roi_heads_module
from vusnet.models import LOSS_NAMES, VUSMaskRCNN
from vusnet.models.heads import (
    MAX_ROI_JITTER,
    CropMemory,
    CropPartStateHead,
    balanced_subset,
    jittered_copies,
    part_mask_loss,
    state_loss,
)
from vusnet.models.toy import toy_batch
from vusnet.models.transform import VUSTransform

H, W = 96, 128


def tiny_batch(n_images: int = 2, seed: int = 0):
    return toy_batch(n_images, H, W, seed)


def light_model(**kw) -> VUSMaskRCNN:
    torch.manual_seed(0)
    args = dict(
        backbone="resnet18",
        min_size=96,
        max_size=128,
        rpn_post_nms_top_n_train=200,
        rpn_pre_nms_top_n_train=400,
        box_batch_size_per_image=64,
        rpn_batch_size_per_image=64,
    )
    args.update(kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return VUSMaskRCNN(**args)


@pytest.mark.parametrize(
    "kw",
    [
        dict(fusion="concat", state_head="mask_branch"),
        dict(fusion="concat_reduce", state_head="box_branch"),
        dict(fusion="sum", state_head="mask_branch", backbones="single_trainable"),
    ],
)
def test_forward_backward_every_head(kw):
    model = light_model(**kw).train()
    images, targets = tiny_batch()
    losses = model(images, targets)
    assert set(losses) == set(LOSS_NAMES)
    assert all(torch.isfinite(v) and v.ndim == 0 for v in losses.values())
    sum(losses.values()).backward()
    state_fc = model.roi_heads.state_head.fc
    assert state_fc.weight.grad is not None and state_fc.weight.grad.abs().sum() > 0
    part_channel = model.roi_heads.mask_predictor.mask_fcn_logits.weight.grad[3]  # channel K = 3
    assert part_channel.abs().sum() > 0
    assert model.rpn.head.conv[0][0].weight.shape[1] == (
        512 if kw["fusion"] == "concat" and "backbones" not in kw else 256
    )

    model.eval()
    with torch.no_grad():
        out = model([images[0], images[1][:, :80, :100]])
    for r, (h, w) in zip(out, [(H, W), (80, 100)], strict=True):
        n = len(r["boxes"])
        assert r["masks"].shape == (n, 1, h, w) and r["part_masks"].shape == (n, 1, h, w)
        assert r["states"].shape == (n, 12) and r["scores"].shape == (n,) and r["labels"].shape == (n,)
        if n:
            assert float(r["states"].min()) >= 0 and float(r["states"].max()) <= 1
            assert float(r["part_masks"].min()) >= 0 and float(r["part_masks"].max()) <= 1


@pytest.mark.parametrize("norm", ["frozen_bn", "bn"])
def test_frozen_backbones_and_bn_statistics_unchanged(norm):
    model = light_model(norm=norm, backbones="two_frozen").train()
    backbone = {k: v.clone() for k, v in model.backbone.state_dict().items()}
    heads = {k: v.clone() for k, v in model.roi_heads.state_dict().items()}
    assert not any(p.requires_grad for p in model.backbone.parameters())
    assert not model.backbone.main.training and not model.backbone.aux.training
    opt = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.01, momentum=0.9)
    images, targets = tiny_batch()
    for _ in range(2):
        opt.zero_grad()
        sum(model(images, targets).values()).backward()
        opt.step()
    model.train()  # a later train() call must not put frozen backbones back in training mode
    assert not model.backbone.main.training
    for k, v in model.backbone.state_dict().items():
        assert torch.equal(v, backbone[k]), f"backbone tensor {k} changed"
    if norm == "bn":
        assert any("running_mean" in k for k in backbone)
    changed = [k for k, v in model.roi_heads.state_dict().items() if not torch.equal(v, heads[k])]
    assert "state_head.fc.weight" in changed and "mask_predictor.mask_fcn_logits.weight" in changed
    feats = model.backbone(torch.rand(1, 3, 64, 64))
    assert not any(f.requires_grad for f in feats.values())  # no autograd graph through frozen backbones


def test_state_targets_follow_proposals(monkeypatch):
    """Each positive RoI's state target is the state vector of the GT box it overlaps most (IoU >= 0.5)."""
    model = light_model().train()
    seen = {}
    original = roi_heads_module.state_loss

    def recording_state_loss(logits, gt_states, mask=None, **kw):
        seen["gt_states"] = gt_states.detach().clone()
        return original(logits, gt_states, mask, **kw)

    def recording_pool(features, rois, image_shapes):
        seen["rois"] = [r.detach().clone() for r in rois]
        return pool(features, rois, image_shapes)

    pool = model.roi_heads.mask_roi_pool.forward
    monkeypatch.setattr(roi_heads_module, "state_loss", recording_state_loss)
    monkeypatch.setattr(model.roi_heads.mask_roi_pool, "forward", recording_pool)
    images, targets = tiny_batch()
    model(images, targets)
    scale = 96 / 96  # min_size equals the image height: the transform keeps the size
    rois = seen["rois"]
    assert sum(len(r) for r in rois) == len(seen["gt_states"]) > 4
    row = 0
    for r, t in zip(rois, targets, strict=True):
        gt_boxes = t["boxes"][:2] * scale  # the person (label 3) is not learnt
        iou = box_iou(r, gt_boxes)
        j = iou.argmax(1)
        assert bool((iou.max(1).values >= 0.5).all())
        assert torch.equal(seen["gt_states"][row : row + len(r)], t["states"][:2][j])
        row += len(r)
    # Both cars must be represented, so a swap of matched indices would be detected.
    assert {0.0, 1.0} <= set(seen["gt_states"][:, 0].tolist())


def test_part_mask_loss_uses_matched_uncommon_gt_only():
    parts = torch.zeros(2, 32, 32, dtype=torch.uint8)
    parts[1] = 1  # GT 1 (uncommon): its part covers the whole RoI; GT 0 is a common car
    labels = torch.tensor([1, 2])
    props = [torch.tensor([[0.0, 0.0, 32.0, 32.0], [0.0, 0.0, 32.0, 32.0]])]
    logits = torch.stack([torch.zeros(28, 28), torch.full((28, 28), 20.0)])
    # RoI 1 -> GT 1: confident and right; RoI 0 -> GT 0 (common) is excluded from L_part.
    right = part_mask_loss(logits, props, [parts], [labels], [torch.tensor([0, 1])], 2, 1.0)
    assert float(right) < 1e-6
    # Swapped assignment: RoI 0 (logit 0) now counts against GT 1 -> log(2) per pixel.
    swapped = part_mask_loss(logits, props, [parts], [labels], [torch.tensor([1, 0])], 2, 1.0)
    assert float(swapped) == pytest.approx(0.6931, abs=1e-3)
    weighted = part_mask_loss(logits, props, [parts], [labels], [torch.tensor([1, 0])], 2, 10.0)
    assert float(weighted) == pytest.approx(6.931, abs=1e-2)  # pos_weight scales positive pixels
    none = part_mask_loss(logits, props, [parts], [labels], [torch.tensor([0, 0])], 2, 1.0)
    assert float(none) == 0.0


def test_state_loss_pos_weight_on_a_hand_made_case():
    """Two RoIs x two items: the set item's cross-entropy is multiplied by pos_weight, closed ones not."""
    logits = torch.tensor([[0.0, 2.0], [-1.0, 0.0]])
    gt = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    log2, sp2, sp1 = (float(F.softplus(torch.tensor(x))) for x in (0.0, 2.0, -1.0))
    # Per item: set y=1, logit 0 -> log 2; closed y=0, logit l -> softplus(l).
    plain = (log2 + sp2 + sp1 + log2) / 4
    assert float(state_loss(logits, gt)) == pytest.approx(plain, abs=1e-6)
    assert float(state_loss(logits, gt, pos_weight=4.0)) == pytest.approx((4 * log2 + sp2 + sp1 + log2) / 4, abs=1e-6)
    # The mask keeps RoI 0 only: (w log 2 + softplus(2)) / 2.
    keep = torch.tensor([True, False])
    assert float(state_loss(logits, gt, keep, pos_weight=4.0)) == pytest.approx((4 * log2 + sp2) / 2, abs=1e-6)
    # All-closed logits (-5 everywhere) on cars with one item set in 12: the weight raises exactly the
    # set items' term, so all-closed is no longer nearly free.
    closed = torch.full((4, 12), -5.0)
    gt12 = torch.zeros(4, 12)
    gt12[:, 0] = 1
    ratio = float(state_loss(closed, gt12, pos_weight=11.0)) / float(state_loss(closed, gt12))
    expected = (11 * float(F.softplus(torch.tensor(5.0))) + 11 * float(F.softplus(torch.tensor(-5.0)))) / (
        float(F.softplus(torch.tensor(5.0))) + 11 * float(F.softplus(torch.tensor(-5.0)))
    )
    assert ratio == pytest.approx(expected, rel=1e-5) and ratio > 9
    with pytest.raises(ValueError, match="state_pos_weight"):
        state_loss(logits, gt, pos_weight=0.0)


def test_jittered_copies_stay_positive_and_inside_the_image():
    boxes = torch.tensor([[10.0, 20.0, 110.0, 70.0], [0.0, 0.0, 30.0, 40.0]])
    torch.manual_seed(3)
    out = jittered_copies(boxes, 5, MAX_ROI_JITTER, (80, 120))
    assert out.shape == (10, 4)
    assert torch.equal(out[0], boxes[0]) and torch.equal(out[5], boxes[1])  # the box itself first
    iou = box_iou(out, boxes)
    own = iou[torch.arange(10), torch.arange(10) // 5]
    assert float(own.min()) >= 0.64 and float(own[1:5].max()) < 1.0  # jittered, yet positive RoIs
    assert float(out[:, 0::2].min()) >= 0 and float(out[:, 0::2].max()) <= 120
    assert float(out[:, 1::2].min()) >= 0 and float(out[:, 1::2].max()) <= 80
    torch.manual_seed(3)
    assert torch.equal(out, jittered_copies(boxes, 5, MAX_ROI_JITTER, (80, 120)))  # seeded: repeats
    assert torch.equal(jittered_copies(boxes, 3, 0.0, (80, 120)), boxes.repeat_interleave(3, 0))
    with pytest.raises(ValueError, match="roi_jitter"):
        jittered_copies(boxes, 2, 0.3, (80, 120))
    with pytest.raises(ValueError, match="uncommon_rois"):
        jittered_copies(boxes, 0, 0.1, (80, 120))


def test_uncommon_rois_reach_the_part_and_state_heads(monkeypatch):
    """With uncommon_rois=4 every image's uncommon car (GT 1 of the toy batch) adds its GT box and three
    jittered copies to the multi-task branch: L_part and L_state see them with that car's targets."""
    seen = {}
    part_original, state_original = roi_heads_module.part_mask_loss, roi_heads_module.state_loss

    def recording_part_loss(logits, proposals, gt_parts, gt_labels, matched_idxs, *args, **kw):
        seen["props"] = [p.detach().clone() for p in proposals]
        seen["idx"] = [i.clone() for i in matched_idxs]
        return part_original(logits, proposals, gt_parts, gt_labels, matched_idxs, *args, **kw)

    def recording_state_loss(logits, gt_states, mask=None, **kw):
        seen["gt_states"] = gt_states.clone()
        return state_original(logits, gt_states, mask, **kw)

    monkeypatch.setattr(roi_heads_module, "part_mask_loss", recording_part_loss)
    monkeypatch.setattr(roi_heads_module, "state_loss", recording_state_loss)
    images, targets = tiny_batch()
    light_model().train()(images, targets)
    plain_rows = [len(p) for p in seen["props"]]

    model = light_model(uncommon_rois=4).train()
    model(images, targets)
    row = 0
    for props, idx, t in zip(seen["props"], seen["idx"], targets, strict=True):
        car = t["boxes"][1]  # the transform keeps the 96 x 128 size
        assert idx[-4:].tolist() == [1, 1, 1, 1]
        assert torch.equal(props[-4], car)
        assert float(box_iou(props[-4:], car[None]).min()) >= 0.64
        assert bool((box_iou(props[:-4], t["boxes"][:2]).max(1).values >= 0.5).all())  # the box sample's
        # The state targets of those rows are the uncommon car's own vector (item 1 set).
        assert torch.equal(seen["gt_states"][row + len(props) - 4 : row + len(props)], t["states"][1].expand(4, 12))
        row += len(props)
    assert row == len(seen["gt_states"]) and min(plain_rows) > 0
    with pytest.raises(ValueError, match="uncommon_rois"):
        light_model(uncommon_rois=-1)
    with pytest.raises(ValueError, match="roi_jitter"):
        light_model(uncommon_rois=2, roi_jitter=0.5)


def test_balanced_subset_lets_every_instance_keep_rois():
    gt_idx = torch.tensor([0] * 9 + [1] * 2 + [2] * 1 + [3] * 4)
    torch.manual_seed(1)
    pick = balanced_subset(gt_idx, 6)
    assert len(pick) == 6 and len(set(pick.tolist())) == 6
    # Four instances, six RoIs: each instance one, then a second for two of those with more than one.
    counts = torch.bincount(gt_idx[pick], minlength=4).tolist()
    assert sorted(counts) == [1, 1, 2, 2] and counts[2] == 1
    assert balanced_subset(gt_idx, 3).numel() == 3 and len(set(gt_idx[balanced_subset(gt_idx, 3)].tolist())) == 3
    torch.manual_seed(1)
    assert torch.equal(pick, balanced_subset(gt_idx, 6))  # seeded: repeats
    assert torch.equal(balanced_subset(gt_idx, 0), torch.arange(16))  # 0: all
    assert torch.equal(balanced_subset(gt_idx, 16), torch.arange(16))
    assert balanced_subset(torch.zeros(0, dtype=torch.int64), 4).numel() == 0


def test_mask_rois_per_image_caps_the_multi_task_branch_only(monkeypatch):
    """mask_rois_per_image=2: L_mask / L_part / L_state see at most two box-sample RoIs per image, of two
    different GT cars, plus the uncommon car's extra RoIs; the box sample and its losses are unchanged."""
    seen = {}
    original = roi_heads_module.maskrcnn_loss

    def recording_mask_loss(logits, proposals, gt_masks, gt_labels, matched_idxs):
        seen["rows"] = [len(p) for p in proposals]
        seen["idx"] = [i.clone() for i in matched_idxs]
        return original(logits, proposals, gt_masks, gt_labels, matched_idxs)

    monkeypatch.setattr(roi_heads_module, "maskrcnn_loss", recording_mask_loss)
    images, targets = tiny_batch()
    losses = {}
    runs = {"all": {}, "capped": dict(mask_rois_per_image=2), "extra": dict(mask_rois_per_image=2, uncommon_rois=3)}
    for name, kw in runs.items():
        model = light_model(**kw).train()
        torch.manual_seed(5)  # same RoI sample
        with torch.no_grad():
            losses[name] = model(images, targets)
        seen[name] = (seen["rows"], seen["idx"])
    assert min(seen["all"][0]) > 2  # the toy batch has more positives than the cap
    assert seen["capped"][0] == [2, 2]
    assert all(len(set(i.tolist())) == 2 for i in seen["capped"][1])  # two cars, one RoI each
    assert seen["extra"][0] == [5, 5] and all(i[-3:].tolist() == [1, 1, 1] for i in seen["extra"][1])
    for k in ("loss_classifier", "loss_box_reg", "loss_objectness"):
        assert float(losses["capped"][k]) == pytest.approx(float(losses["all"][k]), rel=1e-6)
    assert float(losses["capped"]["loss_mask"]) != pytest.approx(float(losses["all"]["loss_mask"]), rel=1e-6)
    with pytest.raises(ValueError, match="mask_rois_per_image"):
        light_model(mask_rois_per_image=-1)


def test_part_and_state_loss_weights_scale_their_terms_only():
    images, targets = tiny_batch()
    losses = {}
    for name, kw in (("plain", {}), ("weighted", dict(part_loss_weight=2.0, state_loss_weight=3.0))):
        model = light_model(**kw).train()  # same initial weights (seed 0)
        torch.manual_seed(5)  # same RoI sample
        with torch.no_grad():
            losses[name] = model(images, targets)
    plain, weighted = losses["plain"], losses["weighted"]
    assert float(weighted["loss_part"]) == pytest.approx(2 * float(plain["loss_part"]), rel=1e-5)
    assert float(weighted["loss_state"]) == pytest.approx(3 * float(plain["loss_state"]), rel=1e-5)
    for k in ("loss_mask", "loss_classifier", "loss_box_reg", "loss_objectness"):
        assert float(weighted[k]) == pytest.approx(float(plain[k]), rel=1e-6)
    with pytest.raises(ValueError, match="part_loss_weight"):
        light_model(part_loss_weight=-1.0)


def test_transform_resizes_part_masks_like_masks_and_pastes_back():
    t = VUSTransform(48, 64, [0.0] * 3, [1.0] * 3)
    images, targets = tiny_batch(1)
    targets[0]["part_masks"] = targets[0]["masks"].clone()
    targets[0]["part_masks"][2] = 0
    batch, out = t(images, [dict(targets[0])])
    m, p = out[0]["masks"], out[0]["part_masks"]
    assert m.shape == p.shape == (3, 48, 64) and batch.image_sizes[0] == (48, 64)
    assert torch.equal(p[:2], m[:2]) and int(p[2].sum()) == 0
    t.eval()
    boxes = torch.tensor([[0.0, 0.0, 32.0, 24.0]])
    res = [{"boxes": boxes, "masks": torch.ones(1, 1, 28, 28), "part_masks": torch.ones(1, 1, 28, 28)}]
    res = t.postprocess(res, [(48, 64)], [(H, W)])
    assert res[0]["part_masks"].shape == (1, 1, H, W)
    assert torch.equal(res[0]["part_masks"], res[0]["masks"])  # pasted into the doubled box
    assert (
        float(res[0]["part_masks"][0, 0, :40, :56].mean()) > 0.9 and float(res[0]["part_masks"][0, 0, 60:].sum()) == 0
    )


def test_uint8_images_are_the_float_images_scaled():
    """The datasets hand on uint8 images; the network's transform scales them on the device."""
    model = light_model().eval()
    g = torch.Generator().manual_seed(3)
    u8 = [torch.randint(0, 256, (3, 70, 90), dtype=torch.uint8, generator=g) for _ in range(2)]
    as_float = [im.float() / 255.0 for im in u8]
    a, _ = model.transform(u8)
    b, _ = model.transform(as_float)
    assert a.tensors.dtype == torch.float32 and a.image_sizes == b.image_sizes
    torch.testing.assert_close(a.tensors, b.tensors, rtol=0, atol=1e-6)
    with torch.no_grad():
        pa, pb = model(u8), model(as_float)
    for x, y in zip(pa, pb, strict=True):
        assert x.keys() == y.keys() and torch.equal(x["labels"], y["labels"])
        torch.testing.assert_close(x["boxes"], y["boxes"], rtol=0, atol=1e-3)
    model.train()
    images, targets = tiny_batch(2)
    u8_images = [(im * 255).round().to(torch.uint8) for im in images]
    losses = model(u8_images, targets)
    assert all(torch.isfinite(v) for v in losses.values())


def test_persons_and_degenerate_boxes_are_dropped():
    model = light_model()
    _, targets = tiny_batch(1)
    targets[0]["boxes"][0, 2] = targets[0]["boxes"][0, 0]  # zero width
    t = model.prepare_targets(targets)[0]
    assert t["labels"].tolist() == [2] and t["masks"].shape[0] == 1 and t["states"].shape == (1, 12)
    with pytest.raises(KeyError, match="states"):
        model.prepare_targets([{k: v for k, v in targets[0].items() if k != "states"}])


def test_init_from_local_torchvision_and_lightning_files(tmp_path):
    torch.manual_seed(1)
    ref = MaskRCNN(resnet_fpn_backbone(backbone_name="resnet18", weights=None, trainable_layers=5), num_classes=91)
    tv_file = tmp_path / "maskrcnn_r18_coco.pth"
    torch.save(ref.state_dict(), tv_file)
    ref_bb = ref.backbone.state_dict()

    model = light_model(weights=str(tv_file))
    for name in ("main", "aux"):
        own = getattr(model.backbone, name).state_dict()
        for k, v in ref_bb.items():
            if k in own:
                assert torch.equal(own[k], v), f"{name}.{k} not loaded"
    # Shapes that differ (91-class predictor, 512-channel heads) stay random; the mask head's first conv
    # has 512 inputs with concat fusion, so it is not loaded either.
    assert not torch.equal(
        model.roi_heads.box_predictor.cls_score.weight[:3], ref.roi_heads.box_predictor.cls_score.weight[:3]
    )

    # A Lightning checkpoint of our own single-backbone stage initialises the auxiliary backbone.
    stage = light_model(backbones="single_trainable")
    ckpt = tmp_path / "pretrain_aux.ckpt"
    torch.save({"state_dict": {f"model.{k}": v for k, v in stage.state_dict().items()}, "epoch": 3}, ckpt)
    model = light_model(main_weights=str(tv_file), aux_weights=str(ckpt), aux_source="main")
    fpn_key = "fpn.layer_blocks.0.0.weight"
    assert torch.equal(model.backbone.main.state_dict()[fpn_key], ref_bb[fpn_key])
    assert torch.equal(model.backbone.aux.state_dict()[fpn_key], stage.backbone.main.state_dict()[fpn_key])

    # A network with a crop head and its memory initialises another from its weights, raw or as a
    # Lightning checkpoint; the memory (training state, a dict in the state dict) is not copied.
    crop = light_model(crop_head=True, crop_memory=16, state_on="uncommon")
    crop.roi_heads.crop_memory.written += 5
    raw, lit = tmp_path / "crop.pth", tmp_path / "crop.ckpt"
    torch.save(crop.state_dict(), raw)
    torch.save({"state_dict": {f"model.{k}": v for k, v in crop.state_dict().items()}}, lit)
    for path in (raw, lit):
        again = light_model(crop_head=True, crop_memory=16, state_on="uncommon", weights=str(path))
        weight = "roi_heads.crop_head.part.weight"
        assert torch.equal(again.state_dict()[weight], crop.state_dict()[weight])
        assert int(again.roi_heads.crop_memory.written) == 0

    with pytest.warns(UserWarning, match="randomly initialised"):
        VUSMaskRCNN(backbone="resnet18", backbones="single_frozen", min_size=64, max_size=64)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        light_model(weights=str(tmp_path / "missing.pth"))


def test_mobilenet_light_variant_trains():
    model = light_model(backbone="mobilenet_v3", backbones="single_trainable", norm="bn").train()
    images, targets = tiny_batch()
    losses = model(images, targets)
    assert set(losses) == set(LOSS_NAMES) and all(torch.isfinite(v) for v in losses.values())


@pytest.mark.parametrize("state_head", ["mask_branch", "box_branch"])
def test_heads_on_boxes_reproduce_the_inference_outputs_of_those_boxes(state_head):
    # Given the boxes inference detected, the heads on boxes give the same part masks and states, also
    # when the transform resizes the images (min_size 64 against images 96 and 80 px high).
    model = light_model(state_head=state_head, min_size=64, max_size=96, box_score_thresh=0.0).eval()
    images, _ = tiny_batch()
    images = [images[0], images[1][:, :80, :100]]
    with torch.no_grad():
        out = model(images)
    assert all(len(r["boxes"]) for r in out)
    on_boxes = model.heads_on_boxes(images, [r["boxes"] for r in out])
    for r, o in zip(out, on_boxes, strict=True):
        assert o["part_masks"].shape == r["part_masks"].shape
        torch.testing.assert_close(o["part_masks"], r["part_masks"], atol=1e-4, rtol=0)  # boxes scaled back and forth
        torch.testing.assert_close(o["states"], r["states"], atol=1e-4, rtol=0)
    # One backbone pass for both gives the same detections and the same heads on the boxes.
    gt = [r["boxes"][:2] for r in out]
    detections, shared = model.detect_and_heads_on_boxes(images, gt)
    for r, d in zip(out, detections, strict=True):
        assert set(d) == set(r)
        for k in r:
            torch.testing.assert_close(d[k], r[k])
    for a, b in zip(shared, model.heads_on_boxes(images, gt), strict=True):
        torch.testing.assert_close(a["part_masks"], b["part_masks"])
        torch.testing.assert_close(a["states"], b["states"])
    # Training mode is kept, no box gives empty results, and a network without those heads returns none.
    model.train()
    empty = model.heads_on_boxes(images, [torch.zeros(0, 4), torch.zeros(0, 4)])
    assert model.training and empty == [{}, {}]
    bare = light_model(part_head=False, state_head="none").eval()
    bare_out = bare.heads_on_boxes(images, [out[0]["boxes"], out[1]["boxes"]])
    assert [set(o) for o in bare_out] == [{"uncommon"}, {"uncommon"}]  # only the box classifier's share
    for o, r in zip(bare_out, out, strict=True):
        assert o["uncommon"].shape == (len(r["boxes"]),) and o["uncommon"].dtype == torch.float32
        assert bool(((o["uncommon"] >= 0) & (o["uncommon"] <= 1)).all())


@pytest.mark.parametrize("mixed_precision, crop_head", [("off", False), ("bf16", False), ("off", True), ("bf16", True)])
def test_part_and_state_heads_fit_a_fixed_batch(mixed_precision, crop_head):
    """Trained on one fixed batch, the part channel and the state head learn its targets, and the heads
    run on the GT boxes (what the evaluator's gtbox_* metrics read) return what was learnt: the uncommon
    car's part (the left half of its box) and its state item. A head whose gradient is lost, or an
    inference path that reads another channel than training wrote, fails here; so does bfloat16 compute
    (``mixed_precision``) that keeps the heads from learning, and so does a crop head (``crop_head``, set
    up as ``model=vus_cpu`` does: its state vector trained on the uncommon car only, extra RoIs of it)
    whose outputs do not reach the losses or the inference results."""
    images, targets = tiny_batch()
    crop = dict(crop_head=True, crop_rois=4, state_on="uncommon") if crop_head else {}
    model = light_model(uncommon_rois=2, mixed_precision=mixed_precision, **crop).train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-3)
    # About 20 steps reach it with this seed; the crop head, from the image's pixels, about 35 and a
    # lower learning rate to settle.
    steps, milestone = (45, 30) if crop_head else (25, 25)
    schedule = torch.optim.lr_scheduler.MultiStepLR(opt, [milestone], 0.1)
    for _ in range(steps):
        loss = sum(model(images, [dict(t) for t in targets]).values())
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
        schedule.step()
    out = model.heads_on_boxes(images, [t["boxes"][:2] for t in targets])
    for o, t in zip(out, targets, strict=True):
        part = o["part_masks"][1, 0] >= 0.5
        truth = t["part_masks"][1].bool()
        iou = float((part & truth).sum() / (part | truth).sum())
        whole_car = float(truth.sum() / t["masks"][1].bool().sum())  # the whole car taken as the part
        assert iou > 0.7 > whole_car
        states = o["states"]
        assert float(states[1, 1]) > 0.5 > float(states[1].clone().index_fill_(0, torch.tensor([1]), 0).max())
        if not crop_head:  # the common car: its own item (state_on=uncommon does not train it)
            assert float(states[0, 0]) > 0.5 > float(states[0, 1:].max())
        # The box classifier on the GT boxes tells the uncommon car from the common one.
        labels, share = t["labels"][:2], o["uncommon"]
        assert float(share[labels == 2].min()) > 0.5 > float(share[labels == 1].max())


def test_crop_head_reads_each_box_at_one_scale_and_returns_the_box_frame():
    head = CropPartStateHead(width=4, crop_size=16, context=0.25, resolution=8, num_states=3)
    # The crop is the box grown by a quarter of its size on each side: a box half the image, centred on
    # an image whose left half is 1 and right half 0, gives a crop that is 1 on its left half.
    image = torch.zeros(1, 3, 40, 40)
    image[..., :20] = 1
    crop = head.crops(image, [torch.tensor([[10.0, 10.0, 30.0, 30.0]])])
    assert crop.shape == (1, 3, 16, 16)
    assert float(crop[0, :, :, :7].min()) == 1.0 and float(crop[0, :, :, 9:].max()) == 0.0
    # Logits over the grown box map to the box: 1 over the box's own region of the crop, 0 around it.
    grown = torch.zeros(1, 1, 24, 24)
    grown[..., 4:20, 4:20] = 1  # the box is the middle 2/3 of the grown box (context 0.25)
    box = head._box_frame(grown)
    assert box.shape == (1, 8, 8) and float(box.min()) == 1.0
    part, states = head(head.crops(torch.randn(2, 3, 40, 50), [torch.tensor([[0.0, 0.0, 20, 30]]), torch.zeros(0, 4)]))
    assert part.shape == (1, 8, 8) and states.shape == (1, 3)
    with pytest.raises(ValueError, match="crop_size"):
        CropPartStateHead(crop_size=20)
    with pytest.raises(ValueError, match="crop_context"):
        CropPartStateHead(context=0.7)


def test_crop_head_network_trains_infers_and_matches_heads_on_boxes():
    model = light_model(crop_head=True, min_size=64, max_size=96, box_score_thresh=0.0).train()
    heads = model.roi_heads
    assert heads.state_head is None and heads.has_states
    assert heads.mask_predictor.mask_fcn_logits.out_channels == 3  # no part channel on the FPN side
    images, targets = tiny_batch()
    losses = model(images, targets)
    assert set(losses) == set(LOSS_NAMES) and all(torch.isfinite(v) for v in losses.values())
    (losses["loss_part"] + losses["loss_state"]).backward()
    assert float(heads.crop_head.part.weight.grad.abs().sum()) > 0
    assert float(heads.crop_head.state[-1].weight.grad.abs().sum()) > 0
    assert heads.mask_head[0][0].weight.grad is None  # the part and state losses stay in the crop head
    model.eval()
    images = [images[0], images[1][:, :80, :100]]
    with torch.no_grad():
        out = model(images)
    assert all(len(r["boxes"]) for r in out)
    on_boxes = model.heads_on_boxes(images, [r["boxes"] for r in out])
    for r, o, (h, w) in zip(out, on_boxes, [(H, W), (80, 100)], strict=True):
        assert r["part_masks"].shape == (len(r["boxes"]), 1, h, w) and r["states"].shape == (len(r["boxes"]), 12)
        torch.testing.assert_close(o["part_masks"], r["part_masks"], atol=1e-4, rtol=0)
        torch.testing.assert_close(o["states"], r["states"], atol=1e-4, rtol=0)
    assert any(k.startswith("roi_heads.crop_head.") for k in model.state_dict())
    no_state = light_model(crop_head=True, state_head="none")
    assert no_state.roi_heads.crop_head.state is None and not no_state.roi_heads.has_states


def test_crop_memory_is_a_ring_sampled_without_repeats():
    memory = CropMemory(4, crop_size=16, resolution=8, num_states=3)
    assert memory.sample(2) is None  # empty
    crops = torch.arange(6, dtype=torch.float32).view(6, 1, 1, 1).expand(6, 3, 16, 16)
    parts = torch.rand(6, 8, 8)
    states = (torch.arange(18).view(6, 3) % 2).float()
    memory.add(crops[:3], parts[:3], states[:3])
    got = memory.sample(10)
    assert got is not None and len(got[0]) == 3  # only what was written
    assert sorted(got[0][:, 0, 0, 0].tolist()) == [0.0, 1.0, 2.0]
    memory.add(crops[3:], parts[3:], states[3:])  # 6 written into 4 slots: 0 and 1 are overwritten
    assert int(memory.written) == 6
    values = memory.sample(10)[0][:, 0, 0, 0]
    assert sorted(values.tolist()) == [2.0, 3.0, 4.0, 5.0]
    entry = int((memory.crops[:, 0, 0, 0] == 5).nonzero()[0])
    torch.testing.assert_close(memory.parts[entry].float(), parts[5], atol=1e-3, rtol=0)
    assert memory.states[entry].tolist() == states[5].tolist()


def test_crop_memory_keeps_uncommon_crops_and_trains_on_them_in_later_steps():
    images, targets = tiny_batch()
    model = light_model(crop_head=True, crop_memory=16, crop_memory_batch=8, crop_rois=2, state_on="uncommon")
    model.train()
    memory = model.roi_heads.crop_memory
    model(images, [dict(t) for t in targets])
    uncommon = sum(int((t["labels"] == 2).sum()) for t in targets)
    assert int(memory.written) >= 2 * uncommon  # every uncommon car's RoIs, its 2 copies at least
    stored = min(int(memory.written), memory.size)
    assert float(memory.parts[:stored].float().amax()) > 0  # their part targets came along
    # A step whose images hold no uncommon car trains the part and state outputs on the recalled crops
    # only; without the memory those losses are 0.
    common = [dict(t, labels=torch.ones_like(t["labels"])) for t in targets]
    losses = model(images, common)
    assert float(losses["loss_part"]) > 0 and float(losses["loss_state"]) > 0
    (losses["loss_part"] + losses["loss_state"]).backward()
    assert float(model.roi_heads.crop_head.part.weight.grad.abs().sum()) > 0
    plain = light_model(crop_head=True, state_on="uncommon").train()
    plain_losses = plain(images, [dict(t, labels=torch.ones_like(t["labels"])) for t in targets])
    assert float(plain_losses["loss_part"]) == 0 and float(plain_losses["loss_state"]) == 0
    # The memory is in the state dict, so a checkpoint carries it.
    again = light_model(crop_head=True, crop_memory=16, crop_memory_batch=8, crop_rois=2, state_on="uncommon")
    buffer = io.BytesIO()
    torch.save(model.state_dict(), buffer)
    again.load_state_dict(torch.load(io.BytesIO(buffer.getvalue()), weights_only=True))
    torch.testing.assert_close(again.roi_heads.crop_memory.crops, memory.crops)
    assert int(again.roi_heads.crop_memory.written) == int(memory.written)
    # Not buffers: DDP would overwrite every rank's memory with rank 0's before each forward pass.
    ring = {id(getattr(memory, name)) for name in memory.RING}
    assert not ring & {id(b) for b in model.buffers()}
    assert memory.to(torch.float64).crops.dtype == torch.float64 and memory.states.dtype == torch.uint8
    smaller = light_model(crop_head=True, crop_memory=8, crop_rois=2, state_on="uncommon")
    with pytest.raises(ValueError, match=r"crop memory: the checkpoint's 'crops' is \(16, 3, 64, 64\)"):
        smaller.load_state_dict(model.state_dict())
    with pytest.raises(ValueError, match="crop_memory needs"):
        light_model(crop_memory=4)
