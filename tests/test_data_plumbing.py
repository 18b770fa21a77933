import json

import numpy as np
import pytest
import torch
from pycocotools.coco import COCO

from augment.vocab import STATE_INDEX, STATE_ITEMS
from datamodules.augmented import EpochIndexSampler
from datamodules.sample import Instance, Sample, box_from_mask, to_tensors
from datamodules.transforms import TrainTransform, crop, hflip, resize, zoom_window
from datamodules.vus_coco import VUSCocoDataset, decode_segmentation, read_states, write_vus_coco


def _sample(H=40, W=60):
    img = np.zeros((H, W, 3), np.uint8)
    img[:, :10] = 255
    m = np.zeros((H, W), bool)
    m[5:20, 2:12] = True
    part = np.zeros((H, W), bool)
    part[5:10, 2:6] = True
    states = np.zeros(12, np.uint8)
    states[STATE_INDEX["door_fl_open"]] = 1
    states[STATE_INDEX["headlight_left_turn"]] = 1
    states[STATE_INDEX["taillight_stop"]] = 1
    kp = np.zeros((17, 3), np.float32)
    kp[5] = [3, 7, 2]  # left shoulder
    inst = Instance(category_id=2, mask=m, part_mask=part, states=states, keypoints=kp)
    return Sample(image=img, instances=[inst], image_id=7, file_name="a.png")


def test_box_from_mask_uses_pixel_edges():
    m = np.zeros((5, 5), bool)
    m[1, 2] = True
    np.testing.assert_array_equal(box_from_mask(m), [2, 1, 3, 2])


def test_flip_mirrors_everything_and_swaps_left_right_states():
    s = _sample()
    f = hflip(s)
    inst, orig = f.instances[0], s.instances[0]
    np.testing.assert_array_equal(inst.mask, orig.mask[:, ::-1])
    np.testing.assert_array_equal(inst.box, box_from_mask(inst.mask))
    np.testing.assert_array_equal(f.image, s.image[:, ::-1])
    on = {STATE_ITEMS[i] for i in np.flatnonzero(inst.states)}
    assert on == {"door_fr_open", "headlight_right_turn", "taillight_stop"}
    assert inst.keypoints[6].tolist() == [60 - 1 - 3, 7, 2]  # left shoulder became the right one
    back = hflip(f)
    np.testing.assert_array_equal(back.instances[0].states, orig.states)
    np.testing.assert_array_equal(back.instances[0].mask, orig.mask)


def test_resize_keeps_masks_boxes_and_parts_consistent():
    s = resize(_sample(), (120, 80))
    inst = s.instances[0]
    assert inst.mask.shape == (80, 120) and inst.part_mask.shape == (80, 120)
    np.testing.assert_array_equal(inst.box, [4, 10, 24, 40])
    assert not (inst.part_mask & ~inst.mask).any()
    image, target = to_tensors(s)
    assert image.shape == (3, 80, 120) and image.dtype == torch.uint8 and int(image.max()) == 255
    assert target["masks"].shape == (1, 80, 120) and target["part_masks"].sum() == inst.part_mask.sum()
    np.testing.assert_array_equal(target["boxes"].numpy()[0], inst.box)
    assert target["states"].shape == (1, 12) and target["labels"].tolist() == [2]


def test_crop_moves_every_label_with_the_pixels():
    s = _sample()
    s.meta["K"] = np.array([[50.0, 0, 30], [0, 50.0, 20], [0, 0, 1]])
    c = crop(s, (1, 4, 31, 24))
    inst = c.instances[0]
    assert c.image.shape == (20, 30, 3) and inst.mask.shape == (20, 30) and inst.part_mask.shape == (20, 30)
    np.testing.assert_array_equal(inst.mask, s.instances[0].mask[4:24, 1:31])
    np.testing.assert_array_equal(inst.box, [1, 1, 11, 16])  # the mask's box, recomputed after the cut
    assert inst.keypoints[5].tolist() == [2, 3, 2]
    np.testing.assert_allclose(c.meta["K"][:2, 2], [29, 16])
    # A keypoint the cut leaves outside becomes invisible; a car cut away has an empty mask (to_tensors drops it).
    away = crop(s, (30, 0, 60, 40))
    assert not away.instances[0].mask.any() and away.instances[0].keypoints[5].tolist() == [0, 0, 0]
    assert len(to_tensors(away)[1]["labels"]) == 0
    with pytest.raises(ValueError, match="a.png: crop window"):
        crop(s, (0, 0, 61, 40))


def test_zoom_holds_the_uncommon_car_and_draws_nothing_when_off():
    rng = np.random.default_rng(0)
    for _ in range(200):
        factor = float(rng.uniform(1.0, 3.0))
        box = np.array(sorted(rng.uniform(0, 100, 2)) + sorted(rng.uniform(0, 80, 2)))[[0, 2, 1, 3]]
        x0, y0, x1, y1 = zoom_window((80, 100), box, factor, rng)
        assert 0 <= x0 < x1 <= 100 and 0 <= y0 < y1 <= 80
        assert abs((x1 - x0) - 100 / factor) <= 0.5 and abs((y1 - y0) - 80 / factor) <= 0.5
        lo, hi = np.floor(box[:2]), np.ceil(box[2:])  # the pixels the box touches
        if hi[0] - lo[0] <= x1 - x0 and hi[1] - lo[1] <= y1 - y0:
            assert x0 <= box[0] and box[2] <= x1 and y0 <= box[1] and box[3] <= y1

    s = _sample()
    common = Instance(category_id=1, mask=np.zeros((40, 60), bool))
    common.mask[30:38, 40:58] = True
    s.instances.append(common)
    s.instances[1].box = box_from_mask(common.mask)
    zoom = TrainTransform(size=(60, 40), zoom_prob=1.0, zoom_range=(2.0, 2.0))
    for seed in range(20):
        z = zoom(s, np.random.default_rng(seed))
        # always around the uncommon car (category 2), whole, at twice its size
        assert z.instances[0].mask.sum() == 4 * s.instances[0].mask.sum()
        assert z.meta["crop"][2] - z.meta["crop"][0] == 30
    off = TrainTransform(size=(60, 40))
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    off(s, a)
    assert a.random() == b.random()  # no zoom: nothing drawn, the sample's stream is unchanged
    with pytest.raises(ValueError, match="zoom_range"):
        TrainTransform(zoom_range=(0.5, 2.0))


def test_vus_coco_roundtrip_and_pycocotools(tmp_path):
    import cv2

    s = _sample()
    cv2.imwrite(str(tmp_path / "a.png"), s.image)
    s.instances[0].extra = {"car_id": 2, "pose": [0.1, 0, 0, 1, 2, 3]}
    person = Instance(
        category_id=3,
        mask=np.pad(np.ones((5, 3), bool), ((30, 5), (40, 17))),
        keypoints=np.ones((17, 3), np.float32),
        extra={"interaction": {"vehicle_index": 0, "part": "door_fl", "label": "get_in"}},
    )
    s.instances.append(person)
    write_vus_coco([s], tmp_path / "vus.json")
    coco = COCO(str(tmp_path / "vus.json"))
    anns = coco.loadAnns(coco.getAnnIds())
    assert len(anns) == 2 and anns[1]["interaction"]["vehicle"] == anns[0]["id"]
    np.testing.assert_array_equal(coco.annToMask(anns[0]).astype(bool), s.instances[0].mask)
    ds = VUSCocoDataset(tmp_path / "vus.json")
    back = ds[0]
    np.testing.assert_array_equal(back.instances[0].part_mask, s.instances[0].part_mask)
    np.testing.assert_array_equal(back.instances[0].states, s.instances[0].states)
    assert back.instances[1].category_id == 3


def test_release_format_six_states_and_polygons(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "r.jpg"), np.zeros((50, 50, 3), np.uint8))
    doc = {
        "images": [{"id": 1, "file_name": "r.jpg", "width": 50, "height": 50}],
        "categories": [{"id": 1, "name": "car"}, {"id": 2, "name": "car_uncommon"}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 2,
                "bbox": [10, 10, 20, 20],
                "iscrowd": 0,
                "area": 400,
                "segmentation": [[10, 10, 30, 10, 30, 30, 10, 30]],
                "segmentation_part": [[10, 10, 20, 10, 20, 20, 10, 20]],
                "states": [0, 1, 0, 0, 0, 0],
            }
        ],
    }
    (tmp_path / "rel.json").write_text(json.dumps(doc))
    inst = VUSCocoDataset(tmp_path / "rel.json")[0].instances[0]
    assert inst.states.tolist() == [0, 1] + [0] * 10
    assert 350 < inst.mask.sum() < 450 and inst.part_mask.sum() < inst.mask.sum()
    with pytest.raises(ValueError, match="'states' must have 12"):
        read_states([1, 0, 0], "x.json: annotation 3")
    with pytest.raises(ValueError, match="x.json.*undecodable"):
        decode_segmentation({"counts": 5, "size": [2, 2]}, 2, 2, "x.json")


def test_crowd_annotations_are_counted_in_skipped_and_logged_once(tmp_path, caplog):
    import cv2

    cv2.imwrite(str(tmp_path / "r.jpg"), np.zeros((50, 50, 3), np.uint8))
    box = [[10, 10, 30, 10, 30, 30, 10, 30]]
    anns = [
        {
            "id": k + 1,
            "image_id": 1,
            "category_id": 1,
            "bbox": [10, 10, 20, 20],
            "iscrowd": crowd,
            "area": 400,
            "segmentation": box,
        }
        for k, crowd in enumerate((0, 1, 1))
    ]
    doc = {"images": [{"id": 1, "file_name": "r.jpg", "width": 50, "height": 50}], "annotations": anns}
    (tmp_path / "crowd.json").write_text(json.dumps(doc))
    with caplog.at_level("WARNING", logger="datamodules.vus_coco"):
        ds = VUSCocoDataset(tmp_path / "crowd.json")
        ds[0], ds[0]
    assert ds.skipped == {"iscrowd": 2}
    assert [inst.extra["id"] for inst in ds[0].instances] == [1]
    assert sum("iscrowd" in r.getMessage() and "crowd.json" in r.getMessage() for r in caplog.records) == 1


def test_epoch_index_sampler_is_deterministic_and_shards():
    s = EpochIndexSampler(10, shuffle=True, seed=3, num_replicas=1, rank=0)
    s.set_epoch(1)
    a = list(s)
    assert all(e == 1 for e, _ in a) and sorted(i for _, i in a) == list(range(10))
    s2 = EpochIndexSampler(10, shuffle=True, seed=3, num_replicas=1, rank=0)
    s2.set_epoch(1)
    assert list(s2) == a
    s2.set_epoch(2)
    assert list(s2) != a
    parts = [EpochIndexSampler(10, seed=3, num_replicas=3, rank=r) for r in range(3)]
    got = [i for p in parts for _, i in p]
    assert len(got) == 12 and set(got) == set(range(10)) and all(len(p) == 4 for p in parts)


# ------------------------------------------------------------------------- masks through worker queues
def _random_target(g: np.random.Generator, n: int, H: int = 50, W: int = 70) -> dict:
    masks = np.zeros((n, H, W), np.uint8)
    for i in range(n):
        y0, x0 = g.integers(0, H - 5), g.integers(0, W - 5)
        masks[i, y0 : y0 + g.integers(1, H - y0), x0 : x0 + g.integers(1, W - x0)] = g.random() < 0.95
        masks[i, y0, x0] = 1
    parts = masks * (g.random((n, H, W)) < 0.3)
    boxes = np.stack([box_from_mask(m.astype(bool)) for m in masks]) if n else np.zeros((0, 4), np.float32)
    return {
        "boxes": torch.as_tensor(boxes),
        "labels": torch.ones(n, dtype=torch.int64),
        "masks": torch.from_numpy(masks),
        "part_masks": torch.from_numpy(parts.astype(np.uint8)),
        "image_id": torch.tensor(3),
        "sample_stats": {"edit/edited": 1},
    }


def _assert_same_target(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k, v in a.items():
        assert torch.equal(v, b[k]) if isinstance(v, torch.Tensor) else v == b[k], k


def test_packed_masks_unpack_to_the_same_target_with_fewer_bytes():
    from datamodules.sample import pack_masks, unpack_batch, unpack_masks

    g = np.random.default_rng(0)
    for n in (0, 1, 6):
        t = _random_target(g, n)
        packed = pack_masks(t)
        assert "masks" not in packed and "part_masks" not in packed
        _assert_same_target(unpack_masks(packed), t)
        if n:
            full = t["masks"].numel() + t["part_masks"].numel()
            assert packed["packed_masks"].numel() + packed["packed_part_masks"].numel() < full
    # Boxes that do not bound their masks (a dataset's own boxes): those masks travel whole, still exact.
    t = _random_target(g, 3)
    t["boxes"][1] = torch.tensor([0.0, 0.0, 2.0, 2.0])
    t["masks"][1, -1, -1] = 1
    packed = pack_masks(t)
    assert packed["packed_windows"][1] == (0, 0, 70, 50)
    _assert_same_target(unpack_masks(packed), t)
    # A target without masks, and batches: unpacking is a no-op on what was never packed.
    bare = {"boxes": torch.zeros(0, 4)}
    assert pack_masks(bare) is bare and unpack_masks(bare) is bare
    images = [torch.zeros(3, 50, 70, dtype=torch.uint8)]
    out_images, out_targets = unpack_batch((images, [packed]))
    assert out_images is images
    _assert_same_target(out_targets[0], t)


def test_to_tensors_packs_without_full_frames_the_same_target():
    from datamodules.sample import pack_masks

    g = np.random.default_rng(1)
    for n in (0, 1, 5):
        H, W = 50, 70
        instances = []
        for i in range(n):
            mask = np.zeros((H, W), bool)
            x0, y0 = int(g.integers(0, W - 10)), int(g.integers(0, H - 10))
            mask[y0 : y0 + int(g.integers(1, 10)), x0 : x0 + int(g.integers(1, 10))] = True
            mask[int(g.integers(H)), int(g.integers(W))] = True  # a stray pixel widens the box
            part = g.random((H, W)) < 0.3 if i % 2 else None  # part pixels outside the car are dropped
            instances.append(Instance(category_id=1 + i % 2, mask=mask, part_mask=part))
        instances.append(Instance(category_id=1, mask=np.zeros((H, W), bool)))  # empty: dropped either way
        s = Sample(image=np.zeros((H, W, 3), np.uint8), instances=instances, image_id=3)
        _, full = to_tensors(s)
        _, direct = to_tensors(s, packed=True)
        expected = pack_masks(full)
        if n:  # a mask of another size than the image is refused by name on both paths
            bad = Sample(image=s.image, instances=[Instance(category_id=1, mask=np.ones((H, W - 1), bool))])
            bad.file_name = "b.png"
            for packed in (False, True):
                with pytest.raises(ValueError, match=r"b.png: instance 0 mask is \(50, 69\)"):
                    to_tensors(bad, packed=packed)
        assert set(direct) == set(expected) and "masks" not in direct
        for k, v in expected.items():
            if isinstance(v, torch.Tensor):
                assert direct[k].dtype == v.dtype and torch.equal(direct[k], v), k
            else:
                assert direct[k] == v, k


class _MaskDataset(torch.utils.data.Dataset):
    """Targets with random masks, the same for a key whatever the process (module level: picklable)."""

    def __len__(self):
        return 4

    def __getitem__(self, key):
        epoch, index = key if isinstance(key, tuple) else (0, key)  # an evaluation sampler yields ints
        t = _random_target(np.random.default_rng([epoch, index]), 1 + index)
        return torch.full((3, 50, 70), index, dtype=torch.uint8), t


class _SelfPackingDataset(_MaskDataset):
    """A dataset that packs its own targets when told to (``packed``), as the project's datasets do."""

    packed = False

    def __getitem__(self, key):
        from datamodules.sample import pack_masks

        image, t = super().__getitem__(key)
        return image, pack_masks(t) if self.packed else t


@pytest.mark.slow
def test_a_fit_with_workers_trains_on_the_masks_the_dataset_made():
    import lightning as L

    from datamodules.datamodule import VUSDataModule

    class Recorder(L.LightningModule):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(1))
            self.seen = []

        def training_step(self, batch, batch_idx):
            self.seen.append(batch)
            return (self.w * 0).sum() + self.w.sum() ** 2

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    dm = VUSDataModule(train=_MaskDataset, batch_size=2, num_workers=1, shuffle=False)
    model = Recorder()
    trainer = L.Trainer(
        max_steps=2,
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    trainer.fit(model, datamodule=dm)
    assert len(model.seen) == 2
    ds = _MaskDataset()
    for b, (images, targets) in enumerate(model.seen):
        for j, (image, target) in enumerate(zip(images, targets, strict=True)):
            ref_image, ref_target = ds[(0, 2 * b + j)]
            assert torch.equal(image, ref_image)
            _assert_same_target(target, ref_target)
    # What crossed the worker queue was packed (the DataModule unpacked it after the transfer).
    _, packed = next(iter(dm.train_dataloader()))
    assert "packed_windows" in packed[0] and "masks" not in packed[0]
    # Outside a Trainer the same loader yields full masks as they are.
    images, targets = next(iter(VUSDataModule(train=_MaskDataset, num_workers=1, shuffle=False).train_dataloader()))
    assert "masks" in targets[0] and "packed_windows" not in targets[0]
    # A dataset with a ``packed`` switch is told to pack itself for a fit's workers, and not otherwise.
    own = VUSDataModule(train=_SelfPackingDataset, batch_size=2, num_workers=1, shuffle=False)
    own.trainer = trainer
    _, packed = next(iter(own.train_dataloader()))
    assert own.datasets["train"].packed is True and "masks" not in packed[0]
    ref = ds[(trainer.current_epoch, 0)][1]  # the sampler starts at the trainer's epoch
    _assert_same_target(own.on_after_batch_transfer((images, packed), 0)[1][0], ref)
    own.trainer = None
    own.train_dataloader()
    assert own.datasets["train"].packed is False
    # Validation goes through the padding wrapper, which passes the switch on to the dataset it wraps.
    own = VUSDataModule(train=_SelfPackingDataset, val=_SelfPackingDataset, num_workers=1, shuffle=False)
    own.trainer = trainer
    _, packed = next(iter(own.val_dataloader()))
    assert own.datasets["val"].packed is True and "masks" not in packed[0]
