"""The synthetic world on disk: reader round trip, labels agree with pixels, COCO, determinism, pairs,
external models, cache."""

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from augment.camera import model_to_camera
from augment.parts import load_parts
from augment.raster import Raster, rasterize
from augment.vocab import LIGHT_STATE_PARTS, PART_NAMES, PART_OPEN_STATE, STATE_INDEX, STATE_ITEMS
from datamodules.apollocar3d import ApolloCar3DTree, load_car_poses, read_image
from datamodules.synthetic import build_world, ensure_world, load_pairs
from datamodules.vus_coco import decode_segmentation
from tests.conftest import near

TINY = dict(
    num_images=4,
    num_test_images=4,
    seed=5,
    resolution=(320, 256),
    num_models=3,
    workers=1,
    uncommon_fraction=0.9,
    min_area=20,
)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return build_world(tmp_path_factory.mktemp("w") / "world", progress=False, paired=True, num_pairs=2, **TINY)


def _tree_digest(root: Path) -> dict:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_tree_round_trips_through_reader(world):
    train = ApolloCar3DTree(world, "train", strict=True)
    val = ApolloCar3DTree(world, "val", strict=True)
    assert len(train) + len(val) == TINY["num_images"] and len(val) == 0  # round(4 * 0.1) = 0 val images
    test = ApolloCar3DTree(world, "all", subdir="test", strict=True)
    assert len(test) == TINY["num_test_images"]
    s = train[0]
    img = train.load_image(s)
    assert img.shape == (256, 320, 3)
    for car in s.cars:
        m = train.model(car.car_id)
        assert 3000 <= len(m.vertices) <= 6000
        assert train.model_name(car.car_id).startswith("synth-")
        parts = load_parts(world / "parts" / f"{train.model_name(car.car_id)}.json", num_faces=len(m.faces))
        assert len(parts.parts) == 10
    # K is Camera_5 scaled to the output size (the tree stores none: the reader's default is Camera_5)
    assert np.isclose(s.K[0, 0], 2304.54786556982)


def _render_instance(world, tree, info_cars, ann, K, H, W):
    """Re-render an image's cars from the files on disk; the mask of ``ann``'s car and its state parts."""
    raster = Raster.empty(H, W)
    face_parts = {}
    for i, car in enumerate(info_cars):
        model = tree.model(car.car_id)
        name = tree.model_name(car.car_id)
        parts = load_parts(world / "parts" / f"{name}.json", num_faces=len(model.faces))
        V = model.vertices.copy()
        opened = ann[i]["opened_parts"] if i in ann else {}
        for pname, deg in opened.items():
            p = parts.parts[pname]
            idx = np.unique(model.faces[p.faces])
            from augment.camera import rotate_about_hinge

            V[idx] = rotate_about_hinge(V[idx], p.hinge.origin, p.hinge.direction, np.deg2rad(deg))
        rasterize(model_to_camera(V, car.pose), model.faces, K, H, W, out=raster, mesh_id=i)
        face_parts[i] = parts.face_labels(len(model.faces))
    return raster, face_parts


def test_labels_agree_with_pixels(world):
    doc = json.loads((world / "vus_test.json").read_text())
    tree = ApolloCar3DTree(world, "all", subdir="test", strict=True)
    by_file = {Path(s.image_path).name: s for s in tree.samples}
    n_uncommon = n_open = n_light = 0
    for im in doc["images"]:
        sample = by_file[Path(im["file_name"]).name]
        H, W = im["height"], im["width"]
        img = read_image(world / im["file_name"])
        assert img.shape == (H, W, 3)
        from augment.camera import APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, scale_intrinsics

        K = scale_intrinsics(APOLLO_CAMERA_5, APOLLO_IMAGE_SIZE, (W, H))
        anns = {a["car_index"]: a for a in doc["annotations"] if a["image_id"] == im["id"]}
        raster, face_parts = _render_instance(world, tree, sample.cars, anns, K, H, W)
        for i, a in anns.items():
            mask = decode_segmentation(a["segmentation"], H, W, "test")
            # instance mask = the rendered silhouette (re-rendered from poses, models, parts and angles)
            assert np.array_equal(mask, raster.mesh_id == i)
            assert a["area"] == mask.sum() == sample.cars[i].area
            rows, cols = np.nonzero(mask)
            assert a["bbox"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1]
            # states match the rendered parts
            states = np.zeros(12, int)
            for pname in a["opened_parts"]:
                states[STATE_INDEX[PART_OPEN_STATE[pname]]] = 1
            for item in a["lights"]:
                states[STATE_INDEX[item]] = 1
            assert a["states"] == states.tolist()
            assert a["category_id"] == (2 if states.any() else 1)
            part = decode_segmentation(a["segmentation_part"], H, W, "test")
            assert not (part & ~mask).any()  # part mask inside the instance mask
            state_parts = set(a["opened_parts"]) | {p for it in a["lights"] for p in LIGHT_STATE_PARTS[it]}
            ids = [PART_NAMES.index(p) for p in state_parts]
            fid = np.where(mask, raster.face_id, 0)  # face ids of this car's pixels only
            expect = mask & np.isin(face_parts[i][fid], ids)
            assert np.array_equal(part, expect)
            if a["category_id"] == 2:
                n_uncommon += 1
            if a["opened_parts"] and part.any():
                n_open += 1
            lit = [it for it in a["lights"]]
            if lit and part.any():
                n_light += 1
                # lit lamps are bright and warm in the image
                px = img[part & ~np.isin(face_parts[i][fid], [PART_NAMES.index(p) for p in a["opened_parts"]])].astype(
                    float
                )
                if len(px):
                    assert px[:, 0].mean() > 150
    assert n_uncommon > 0 and n_open > 0


def test_pycocotools_loads_vus_test(world):
    from pycocotools import mask as mask_utils
    from pycocotools.coco import COCO

    coco = COCO(str(world / "vus_test.json"))
    assert sorted(coco.getCatIds()) == [1, 2, 3]
    assert len(coco.getImgIds()) == TINY["num_test_images"]
    for a in coco.loadAnns(coco.getAnnIds()):
        m = coco.annToMask(a)
        assert m.sum() == a["area"]
        assert np.allclose(mask_utils.toBbox(a["segmentation"]), a["bbox"])
        assert len(a["states"]) == len(STATE_ITEMS)


def test_paired_renders(world):
    pairs = load_pairs(world)
    assert len(pairs) == 2
    lit_any = 0
    for p in pairs:
        assert p.closed.shape == p.opened.shape == (256, 320, 3)
        assert p.opening["part"] in PART_OPEN_STATE and 0 < p.opening["angle_deg"] <= 80
        diff = np.any(p.closed != p.opened, axis=2)
        # only the target car changes (plus its contact with what it now covers/uncovers)
        changed_region = p.instance_closed | p.instance_opened
        assert diff.any()
        assert not (diff & ~changed_region).any()
        assert not (p.part_mask & ~p.instance_opened).any()
        # the third render: the opened scene with one light state of the same car on
        if p.opening["light"] is None:
            assert p.lit is None and p.lamp_mask is None
            continue
        lit_any += 1
        assert p.opening["light"] in LIGHT_STATE_PARTS and p.lit.shape == p.opened.shape
        assert not (p.lamp_mask & ~p.instance_opened).any()
        brighter = p.lit.astype(int).sum(2) > p.opened.astype(int).sum(2) + 30
        assert not (np.any(p.lit != p.opened, axis=2) & ~near(p.instance_opened, 12)).any()  # lamps and glow
        if p.lamp_mask.sum() >= 5:
            assert brighter[p.lamp_mask].mean() > 0.8
    assert lit_any >= 1


@pytest.mark.slow
def test_same_seed_byte_identical_and_workers_do_not_matter(world, tmp_path):
    again = build_world(tmp_path / "again", progress=False, paired=True, num_pairs=2, **{**TINY, "workers": 2})
    assert _tree_digest(world) == _tree_digest(again)
    other = build_world(tmp_path / "other", progress=False, **{**TINY, "seed": 6, "num_test_images": 0})
    a = (world / "images" / "synth_000000_Camera_5.jpg").read_bytes()
    assert a != (other / "images" / "synth_000000_Camera_5.jpg").read_bytes()


def test_an_interrupted_build_keeps_its_marker_and_leaves_no_temporary(tmp_path, monkeypatch):
    """A signal can raise between an atomic write's mkstemp and its ``try`` (leaving the temporary file
    behind); the build sweeps such files from the partial world it leaves marked."""
    import tempfile

    from augment.io import TMP_TAG
    from datamodules.synthetic import world as world_mod

    written, original = [], world_mod.write_bytes

    def write_then_stop(path, data, fsync=True):
        if written:
            fd, _ = tempfile.mkstemp(dir=Path(path).parent, prefix=f".{Path(path).name}{TMP_TAG}")
            os.close(fd)
            raise KeyboardInterrupt
        written.append(path)
        return original(path, data, fsync=fsync)

    monkeypatch.setattr(world_mod, "write_bytes", write_then_stop)
    out = tmp_path / "world"
    with pytest.raises(KeyboardInterrupt):
        build_world(out, progress=False, **{**TINY, "num_test_images": 0})
    assert (out / world_mod.PARTIAL_MARKER).is_file() and not (out / "world.json").exists()
    assert len(written) == 1 and Path(written[0]).is_file()
    assert not [p for p in out.rglob("*") if TMP_TAG in p.name]


def test_ensure_world_caches_by_settings(tmp_path):
    s = dict(num_images=1, num_test_images=1, seed=1, resolution=[160, 128], num_models=3, workers=1)
    p1 = ensure_world(s, cache_root=tmp_path, progress=False)
    mtime = (p1 / "world.json").stat().st_mtime_ns
    p2 = ensure_world(s, cache_root=tmp_path, progress=False)
    assert p1 == p2 and (p2 / "world.json").stat().st_mtime_ns == mtime
    p3 = ensure_world({**s, "seed": 2}, cache_root=tmp_path, progress=False)
    assert p3 != p1
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]
    with pytest.raises(ValueError, match="unknown synthetic world settings"):
        ensure_world({"num_imgs": 3}, cache_root=tmp_path)


def test_external_real_models_and_poses(apollo_shared, real_parts_dir, tmp_path):
    # The real models with their automatic part annotations (vusnet-parts annotate).
    w = build_world(
        tmp_path / "ext",
        progress=False,
        num_images=2,
        num_test_images=2,
        seed=0,
        resolution=(320, 256),
        workers=1,
        uncommon_fraction=1.0,
        models_dir=str(apollo_shared / "car_models_json"),
        parts_dir=str(real_parts_dir),
        poses_dir=str(apollo_shared / "car_poses"),
    )
    tree = ApolloCar3DTree(w, "all", strict=True)
    assert {tree.model_name(c.car_id) for s in tree.samples for c in s.cars} <= {
        p.stem for p in (apollo_shared / "car_models_json").glob("*.json")
    }
    # real poses are used as they are
    real = load_car_poses(sorted((apollo_shared / "car_poses").glob("*.json"))[0])
    mine = load_car_poses(w / "car_poses" / "synth_000000_Camera_5.json")
    assert np.allclose([c.pose for c in real], [c.pose for c in mine])
    # real model files are copied unchanged; ids are the ApolloCar3D ones
    for p in (apollo_shared / "car_models_json").glob("*.json"):
        assert (w / "car_models_json" / p.name).read_bytes() == p.read_bytes()
    doc = json.loads((w / "vus_test.json").read_text())
    assert any(a["category_id"] == 2 for a in doc["annotations"])
    assert sorted(p.name for p in (w / "parts").glob("*.json")) == sorted(p.name for p in real_parts_dir.glob("*.json"))


def test_cli_builds_world_and_preview(tmp_path, capsys):
    from vusnet.cli.synth import _rewrite_pairs, main

    assert _rewrite_pairs(["resolution=320,256", "seed=3"]) == ["resolution=[320,256]", "seed=3"]
    out = tmp_path / "cli"
    main(
        [
            f"out={out}",
            "num_images=1",
            "num_test_images=2",
            "seed=3",
            "resolution=320,256",
            "num_models=3",
            "workers=1",
            "progress=false",
            "preview_images=2",
        ]
    )
    assert (out / "vus_test.json").is_file() and (out / "preview.png").is_file()
    assert read_image(out / "preview.png").shape[1] == 2 * 846
    assert "synthetic world" in capsys.readouterr().out
