"""``vusnet-bench augment fidelity=true`` on the synthetic world's paired renders: the edit scene rebuilt
from the world matches the render, the figures are finite, the edit is closer to the ground truth than the
unedited image, and the JSON keys."""

import json
import math

import numpy as np
import pytest

from augment.edit import render_scene
from datamodules.synthetic import build_world, load_pairs
from vusnet.bench.augment import ENVMAP_KEYS, WARP_NAMES, PairedWorldScenes, _psnr_ssim, main, paired_fidelity

TINY = dict(num_images=0, num_test_images=0, seed=5, resolution=(320, 256), num_models=3, workers=1, min_area=20)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return build_world(tmp_path_factory.mktemp("pw") / "world", progress=False, paired=True, num_pairs=3, **TINY)


def test_scene_rebuilt_from_world_matches_the_closed_render(world):
    scenes = PairedWorldScenes(world)
    for pair in load_pairs(world):
        scene = scenes.scene(pair)
        i = pair.opening["car_index"]
        assert scene.image is pair.closed and len(scene.cars) == len(pair.opening["cars"])
        mesh = render_scene(scene).mesh_id
        # Every visible pixel of the target car in the world's render is that car in the edit's z-buffer
        # (the edit scene has no roadside structures, so it may show more of the car, never less).
        inside = (mesh[pair.instance_closed] == i).mean()
        assert inside > 0.98, (pair.pair_id, inside)


def test_identity_and_unknown_car_is_named(world, tmp_path):
    pair = load_pairs(world)[0]
    p, s = _psnr_ssim(pair.opened, pair.opened, pair.part_mask | pair.instance_opened)
    assert p > 100 and s == pytest.approx(1.0)
    pair.opening = {**pair.opening, "cars": [{**pair.opening["cars"][0], "car_id": 987654}]}
    with pytest.raises(ValueError, match=r"opening.json: cars\[0\].car_id 987654"):
        PairedWorldScenes(world).scene(pair)


def test_paired_fidelity_finite_and_edit_beats_unedited(world):
    fid = paired_fidelity(world)
    assert fid["pairs"] == 3 and fid["count"] + fid["skipped_small_region"] == 3 and fid["count"] >= 2
    for w in WARP_NAMES:
        for e in ENVMAP_KEYS:
            psnr, ssim = fid[w][e]["psnr"], fid[w][e]["ssim"]
            assert math.isfinite(psnr) and 0 < psnr < 100 and -1 <= ssim <= 1, (w, e, fid[w][e])
            # Doing nothing leaves the closed part where the opened one should be: the edit must be closer.
            assert psnr > fid["unedited"]["psnr"], (w, e, fid[w][e], fid["unedited"])


def test_main_json_keys(world, tmp_path):
    out = tmp_path / "augment.json"
    res = main(["speed=false", "fidelity=true", f"world={world}", f"out={out}"])
    doc = json.loads(out.read_text())
    assert "ms_per_vehicle" not in doc and "fidelity_real" not in doc
    assert doc["fidelity"]["count"] == res["fidelity"]["count"] >= 2
    for w in WARP_NAMES:
        for e in ENVMAP_KEYS:
            assert set(doc["fidelity"][w][e]) >= {"psnr", "ssim"}
            assert np.isfinite([doc["fidelity"][w][e]["psnr"], doc["fidelity"][w][e]["ssim"]]).all()
    with pytest.raises(SystemExit, match="fidelity_source"):
        main(["speed=false", "fidelity=true", "fidelity_source=nope"])


def test_lamps_region_is_measured_against_the_lit_render(world, monkeypatch):
    """Pairs with a light state get a second edit with the light on; over the lamp pixels it wrote, the lit
    edit is closer to ``lit.png`` than the unlit closed image (the tiny world's lamps are small: any pixel
    counts here)."""
    import vusnet.bench.augment as bench

    lit = [p for p in load_pairs(world) if p.lit is not None]
    assert lit and all(p.lamp_mask is not None for p in lit)
    monkeypatch.setattr(bench, "MIN_REGION_PIXELS", 1)
    fid = paired_fidelity(world)
    for w in WARP_NAMES:
        lamps = fid[w]["envmap"]["regions"]["lamps"]
        assert lamps["count"] >= 1
        assert lamps["psnr"] > fid[w]["envmap"]["unedited_regions"]["lamps"]["psnr"]


def test_lamp_emission_option_lights_the_lamps_with_that_strength(world, monkeypatch):
    """``lamp_emission=E`` measures the lamps at that emission (recorded in the result); the whole part does
    not depend on it; a value that is not a positive number is refused by name."""
    import vusnet.bench.augment as bench

    monkeypatch.setattr(bench, "MIN_REGION_PIXELS", 1)
    default, dim = paired_fidelity(world), paired_fidelity(world, lamp_emission=0.3)
    assert default["lamp_emission"] is None and dim["lamp_emission"] == 0.3
    for w in WARP_NAMES:
        assert dim[w]["envmap"]["psnr"] == default[w]["envmap"]["psnr"]
        assert dim[w]["envmap"]["regions"]["lamps"]["psnr"] != default[w]["envmap"]["regions"]["lamps"]["psnr"]
    for bad in ("abc", "0", "-2", "nan"):
        with pytest.raises(SystemExit, match="lamp_emission"):
            main(["speed=false", "fidelity=true", f"world={world}", f"lamp_emission={bad}"])


def test_grain_brings_the_synthesised_regions_to_the_renders_noise(world, monkeypatch):
    """The world's renders carry sensor noise everywhere; without grain the reverse side and the opening the
    edit synthesises are smooth, with it they are not. (The level follows the edit's own brightness, which
    need not be the truth's: a reverse side shaded too dark gets the darker pixels' stronger noise.)"""
    import vusnet.bench.augment as bench

    monkeypatch.setattr(bench, "MIN_REGION_PIXELS", 1)
    on, off = paired_fidelity(world), paired_fidelity(world, grain=False)
    assert on["grain"] and not off["grain"]
    measured = 0
    for r in ("reverse_side", "opening"):
        a, b = on["inverse"]["envmap"]["regions"][r], off["inverse"]["envmap"]["regions"][r]
        if math.isnan(a["noise"]):
            continue
        measured += 1
        assert b["noise"] < 0.5 * b["truth_noise"], (r, b)
        assert a["noise"] > max(0.5 * a["truth_noise"], 2.0 * b["noise"]), (r, a, b)
    assert measured >= 1
