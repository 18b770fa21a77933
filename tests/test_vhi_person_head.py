"""VUSMaskRCNN person_head: people and COCO keypoints next to the car classes; off = the VUS network as
before (persons dropped from the targets, no keypoint branch)."""

from __future__ import annotations

import warnings

import torch

from vusnet.models import LOSS_NAMES, VUSMaskRCNN
from vusnet.models.toy import toy_batch
from vusnet.models.vus_rcnn import KEYPOINT_LOSS, reindex_interactions

H, W = 96, 128
SMALL = dict(
    backbone="mobilenet_v3",
    min_size=96,
    max_size=128,
    rpn_post_nms_top_n_train=200,
    rpn_pre_nms_top_n_train=400,
    box_batch_size_per_image=64,
    rpn_batch_size_per_image=64,
    keypoint_layers=(32, 32),
)


def model(**kw) -> VUSMaskRCNN:
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return VUSMaskRCNN(**{**SMALL, **kw})


def batch_with_people(visible: bool = True):
    """The toy batch (car, uncommon car, person at [2, 2, 30, 30]) with person keypoints and the record
    "person 2 get_in door_fl of vehicle 1"."""
    images, targets = toy_batch(2, H, W)
    for t in targets:
        kp = torch.zeros(3, 17, 3)
        g = torch.Generator().manual_seed(1)
        kp[2, :, :2] = 4 + 24 * torch.rand(17, 2, generator=g)
        kp[2, :, 2] = 2.0 if visible else 0.0
        t["keypoints"] = kp
        t["interactions"] = torch.tensor([[2, 1, 0, 2]])
    return images, targets


def test_off_drops_people_and_has_no_keypoint_branch():
    net = model().train()
    assert net.roi_heads.keypoint_head is None and not net.person_head
    assert net.roi_heads.box_predictor.cls_score.out_features == 3
    assert not any("keypoint" in k for k in net.state_dict())
    images, targets = batch_with_people()
    prepared = net.prepare_targets(targets)
    assert all(p["labels"].tolist() == [1, 2] for p in prepared)
    assert all(p["interactions"].shape == (0, 4) for p in prepared)  # its person was dropped
    torch.manual_seed(1)
    with_people = net(images, targets)
    assert set(with_people) == set(LOSS_NAMES) == set(net.loss_names)
    # The same as a batch that never had the person: the person was dropped, nothing else changed.
    fields = ("boxes", "labels", "masks", "part_masks", "states")
    cars_only = [
        {k: v[:2] if k in fields else v for k, v in t.items() if k not in ("keypoints", "interactions")}
        for t in targets
    ]
    torch.manual_seed(1)
    without = net(images, cars_only)
    for k in LOSS_NAMES:
        assert torch.equal(with_people[k], without[k]), k
    net.eval()
    with torch.no_grad():
        out = net(images)
    assert "keypoints" not in out[0]


def test_on_learns_people_and_keypoints():
    net = model(person_head=True).train()
    assert net.roi_heads.box_predictor.cls_score.out_features == 4  # background, car, car_uncommon, person
    assert net.roi_heads.mask_predictor.mask_fcn_logits.out_channels == 5  # + the part channel
    assert net.keep_labels == (1, 2, 3) and net.loss_names == (*LOSS_NAMES, KEYPOINT_LOSS)
    images, targets = batch_with_people()
    prepared = net.prepare_targets(targets)
    assert prepared[0]["labels"].tolist() == [1, 2, 3] and prepared[0]["interactions"].tolist() == [[2, 1, 0, 2]]
    losses = net(images, targets)
    assert set(losses) == set(net.loss_names)
    assert all(torch.isfinite(v) for v in losses.values())
    assert losses[KEYPOINT_LOSS] > 0
    sum(losses.values()).backward()
    grad = net.roi_heads.keypoint_predictor.kps_score_lowres.weight.grad
    assert grad is not None and grad.abs().sum() > 0
    # Visibility-aware: people whose keypoints are all unlabelled (v = 0) give no keypoint loss.
    net.zero_grad()
    images, targets = batch_with_people(visible=False)
    assert net(images, targets)[KEYPOINT_LOSS].item() == 0.0
    # Inference: keypoints for detections labelled person, zeros for cars; in input-image pixels.
    net.eval()
    net.roi_heads.score_thresh = 0.0
    with torch.no_grad():
        out = net(images)
    for o in out:
        n = len(o["boxes"])
        assert o["keypoints"].shape == (n, 17, 3) and o["keypoints_scores"].shape == (n, 17)
        cars = o["labels"] != 3
        assert not o["keypoints"][cars].any()
        if (~cars).any():
            assert (o["keypoints"][~cars][..., 2] == 1).all()


def test_mask_branch_and_keypoints_on_given_boxes():
    net = model(person_head=True).eval()
    images, _ = batch_with_people()
    with torch.no_grad():
        im, _ = net.transform(images)
        feats = net.backbone(im.tensors)
        boxes = [torch.tensor([[8.0, 10.0, 60.0, 70.0], [64.0, 20.0, 120.0, 88.0]]), torch.zeros(0, 4)]
        out = net.roi_heads.mask_branch(feats, boxes, im.image_sizes)
        kps, scores = net.roi_heads.keypoints_of(feats, boxes, im.image_sizes)
    assert out["mask_features"].shape == (2, 256, 14, 14)
    assert out["part_masks"].shape == (2, 28, 28) and out["states"].shape == (2, 12)
    assert ((out["states"] >= 0) & (out["states"] <= 1)).all()
    assert kps[0].shape == (2, 17, 3) and kps[1].shape == (0, 17, 3) and scores[0].shape == (2, 17)


def test_reindex_interactions():
    keep = torch.tensor([True, False, True, True])
    rows = torch.tensor([[2, 3, 0, 1], [1, 3, 2, 2], [3, 0, 4, 0]])
    assert reindex_interactions(rows, keep).tolist() == [[1, 2, 0, 1], [2, 0, 4, 0]]
