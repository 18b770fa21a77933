"""Sensor grain (augment.edit.grain): the image's noise is measured per brightness and put back into the
pixels an edit synthesised, so that an edited part is not smoother than the photograph around it."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from augment.edit import CarEdit, EditConfig, PartMotion, edit_scene
from augment.edit.grain import BINS, Grain, add_grain, estimate_grain
from tests.edit_scenes import make_scene, pose_front_left


def _noise_mad(image: np.ndarray, mask: np.ndarray) -> float:
    """Noise std of the green channel over ``mask`` (away from its border), by the residual's MAD."""
    g = image[..., 1].astype(np.float32)
    res = g - cv2.GaussianBlur(g, (0, 0), 1.0)
    inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    return float(1.4826 * np.median(np.abs(res[inner])) / 0.873)


def _textured(rng: np.random.Generator, sigma) -> np.ndarray:
    """A 300x400 image with a ramp, sharp-edged blocks and noise of std ``sigma(level)`` (one per pixel
    for all three channels), rounded to uint8."""
    y, x = np.mgrid[0:300, 0:400]
    base = 40.0 + 0.45 * x + 0.0 * y
    base[(x // 50 + y // 50) % 2 == 0] += 60.0  # edges, which must not count as noise
    noise = rng.standard_normal(base.shape) * sigma(base)
    return np.clip(np.round(base + noise)[..., None].repeat(3, axis=2), 0, 255).astype(np.uint8)


def test_estimate_recovers_the_noise_level_per_brightness():
    rng = np.random.default_rng(0)
    flat = estimate_grain(_textured(rng, lambda b: np.full_like(b, 3.0)))
    assert flat.sigma.shape == (BINS, 3)
    np.testing.assert_allclose(flat.sigma, 3.0, rtol=0.12)
    # dark pixels noisier than bright ones, as sRGB makes shot noise
    graded = estimate_grain(_textured(rng, lambda b: np.where(b < 128, 5.0, 1.5)))
    assert graded.at(60)[1] == pytest.approx(5.0, rel=0.15)
    assert graded.at(220)[1] == pytest.approx(1.5, rel=0.2)
    # a clean image has none beyond the rounding of its ramp to uint8 (about 0.4 levels)
    clean = estimate_grain(_textured(rng, lambda b: np.zeros_like(b)))
    assert float(clean.sigma.max()) < 0.6
    with pytest.raises(ValueError, match="uint8"):
        estimate_grain(np.zeros((10, 10, 3), np.float32))


def test_add_grain_tops_up_only_the_missing_noise():
    rng = np.random.default_rng(1)
    grain = Grain(sigma=np.full((BINS, 3), 4.0, np.float32))
    region = np.zeros((120, 120), bool)
    region[10:110, 10:110] = True
    smooth = np.full((120, 120, 3), 100.0, np.float32)
    add_grain(smooth, region, grain, rng)
    assert _noise_mad(smooth, region) == pytest.approx(4.0, rel=0.1)
    assert (smooth[~region] == 100.0).all()  # nothing outside the region
    # the same draw in every channel
    np.testing.assert_array_equal(smooth[..., 0], smooth[..., 2])
    # a region as noisy as the image already gets (almost) nothing
    noisy = 100.0 + 4.0 * rng.standard_normal((120, 120, 1)).astype(np.float32).repeat(3, axis=2)
    before = noisy.copy()
    add_grain(noisy, region, grain, rng)
    assert float(np.abs(noisy - before).max()) < 2.5
    # half the noise: topped up to the level
    half = 100.0 + 2.0 * rng.standard_normal((120, 120, 1)).astype(np.float32).repeat(3, axis=2)
    add_grain(half, region, grain, rng)
    assert _noise_mad(half, region) == pytest.approx(4.0, rel=0.12)


def test_edited_pixels_carry_the_source_noise():
    # rear-left views: the opened doors show their reverse side, and the body openings are revealed; the
    # farther car is edited first, so the nearer car's draws come after its grain
    clean = make_scene([pose_front_left(heading=0.3, z=8.0), pose_front_left(heading=0.3, z=16.0, x=3.5)])
    rng = np.random.default_rng(2)
    noisy_image = np.clip(clean.image + 3.0 * rng.standard_normal(clean.image.shape[:2] + (1,)), 0, 255)
    scene = replace(clean, image=np.round(noisy_image).astype(np.uint8))
    edit = [CarEdit(i, (PartMotion("door_fl", np.deg2rad(55.0)),)) for i in (0, 1)]
    # a random dark interior: the edit's own draws must not change with grain on or off
    dark = EditConfig(interior="dark")
    on = edit_scene(scene, np.random.default_rng(0), dark, edits=edit, record_regions=True)
    off = edit_scene(scene, np.random.default_rng(0), replace(dark, grain=False), edits=edit, record_regions=True)
    for name in ("reverse_side", "opening"):
        region = on.regions[name]
        assert region.sum() > 100, name
        np.testing.assert_array_equal(region, off.regions[name])
        # synthesised pixels are smooth without grain (one shade per part, one interior gray): what the
        # grain adds is the whole of the source's noise
        added = on.image[region].astype(float) - off.image[region].astype(float)
        assert float(np.std(added)) == pytest.approx(3.0, rel=0.25), name
        # the same interior levels and shades, with noise around them
        assert abs(float(np.median(added))) <= 1.0 and float(np.mean(np.abs(added) > 12)) < 0.01, name
    assert _noise_mad(off.image, off.regions["reverse_side"]) < 0.5
    assert _noise_mad(on.image, on.regions["reverse_side"]) == pytest.approx(3.0, rel=0.25)
    # the rest of the image is the same, and the labels too
    written = on.regions["reverse_side"] | on.regions["opening"] | on.regions["outer_side"]
    np.testing.assert_array_equal(on.image[~written], off.image[~written])
    assert len(on.labels) == 2
    for a, b in zip(on.labels, off.labels, strict=True):
        np.testing.assert_array_equal(a.part_mask, b.part_mask)
    # deterministic: the same seed gives the same grain
    again = edit_scene(scene, np.random.default_rng(0), dark, edits=edit)
    np.testing.assert_array_equal(again.image, on.image)
