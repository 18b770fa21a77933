import cv2
import numpy as np
import pytest

from datamodules.augmented import instance_png_set
from datamodules.instance_png import CityscapesCars, KittiInstanceCars


def test_cityscapes_cars(tmp_path):
    d = tmp_path / "leftImg8bit" / "val" / "aachen"
    g = tmp_path / "gtFine" / "val" / "aachen"
    d.mkdir(parents=True)
    g.mkdir(parents=True)
    cv2.imwrite(str(d / "aachen_000000_000019_leftImg8bit.png"), np.zeros((32, 64, 3), np.uint8))
    ids = np.zeros((32, 64), np.uint16)
    ids[2:12, 2:20] = 26000  # car 0
    ids[15:30, 30:60] = 26001  # car 1
    ids[0:5, 50:60] = 24000  # a person: not a car
    ids[20:25, 0:5] = 26  # car pixels without an instance: crowd region, skipped
    cv2.imwrite(str(g / "aachen_000000_000019_gtFine_instanceIds.png"), ids)
    s = CityscapesCars(tmp_path, "val")[0]
    assert [i.category_id for i in s.instances] == [1, 1]
    assert sorted(int(i.mask.sum()) for i in s.instances) == [180, 450]
    image, target = instance_png_set("cityscapes", tmp_path, "val", size=(32, 16))[0]
    assert image.shape == (3, 16, 32) and target["boxes"].shape == (2, 4)


def test_kitti_instances_with_holdout(tmp_path):
    (tmp_path / "training" / "image_2").mkdir(parents=True)
    (tmp_path / "training" / "instance").mkdir()
    for k in range(5):
        cv2.imwrite(str(tmp_path / "training" / "image_2" / f"{k:06d}.png"), np.zeros((20, 30, 3), np.uint8))
        ids = np.zeros((20, 30), np.uint16)
        ids[1:11, 1:11] = 26 * 256 + 1
        cv2.imwrite(str(tmp_path / "training" / "instance" / f"{k:06d}.png"), ids)
    assert len(KittiInstanceCars(tmp_path)[0].instances) == 1
    train = instance_png_set("kitti", tmp_path, "training", holdout="train")
    val = instance_png_set("kitti", tmp_path, "training", holdout="val")
    assert len(train) == 4 and len(val) == 1
    assert set(train.dataset.images).isdisjoint(val.dataset.images)
    with pytest.raises(ValueError, match="instance"):
        KittiInstanceCars(tmp_path / "nope")
