"""augment.shading: SH irradiance, lat-long layout, BRDF terms."""

import numpy as np
import pytest

from augment.shading import EnvMap, directions_to_latlong, latlong_directions, linear_to_srgb, shade, srgb_to_linear


def _uniform(value=1.0, h=32):
    return EnvMap(np.full((h, 2 * h, 3), value, np.float32), sun_direction=[0, -1, 0], sun_irradiance=[0, 0, 0])


def test_latlong_layout_and_round_trip():
    d = latlong_directions(16, 32)
    assert np.allclose(np.linalg.norm(d, axis=-1), 1)
    assert d[0, 16, 1] < -0.99  # row 0 looks up (-y)
    assert d[-1, 16, 1] > 0.99
    # azimuth 0 (column centre between 15 and 16) looks along +z, column 24 (phi = +pi/2 - ...) toward +x
    assert d[8, 24, 0] > 0.9
    col, row = directions_to_latlong(d.reshape(-1, 3), 16, 32)
    cc, rr = np.meshgrid(np.arange(32), np.arange(16))
    assert np.allclose(col, cc.reshape(-1), atol=1e-6) and np.allclose(row, rr.reshape(-1), atol=1e-6)


def test_uniform_sky_irradiance_is_pi_times_radiance():
    env = _uniform(0.7)
    n = np.random.default_rng(0).normal(size=(50, 3))
    e = env.irradiance(n / np.linalg.norm(n, axis=1, keepdims=True))
    assert np.allclose(e, np.pi * 0.7, rtol=0.01)


def test_upper_hemisphere_sky_lights_up_facing_normals_only():
    h = 64
    img = np.zeros((h, 2 * h, 3), np.float32)
    img[: h // 2] = 1.0
    env = EnvMap(img, [0, -1, 0], [0, 0, 0])
    e_up, e_side, e_down = env.irradiance(np.array([[0, -1, 0], [1, 0, 0], [0, 1, 0.0]]))[:, 0]
    assert e_up == pytest.approx(np.pi, rel=0.05)
    assert e_side == pytest.approx(np.pi / 2, rel=0.05)
    assert e_down < 0.1 * np.pi


def test_sun_lambert_term_and_shadow():
    env = EnvMap(np.zeros((16, 32, 3), np.float32), sun_direction=[0, -1, 0], sun_irradiance=[3.0, 2.0, 1.0])
    n = np.array([[0, -1, 0.0], [0, -1, 0.0]])
    v = np.array([[0, -1, 0.0], [0, -1, 0.0]])
    out = shade(n, v, albedo=[1.0, 1.0, 1.0], env=env, specular=0.0, roughness=1.0, sun_visibility=[1.0, 0.0])
    # F0 = 0 but GGX Schlick still adds (1-vdh)^5 = 0 at normal view; diffuse = E / pi.
    assert np.allclose(out[0], np.array([3.0, 2.0, 1.0]) / np.pi, rtol=0.02)
    assert np.allclose(out[1], 0.0, atol=1e-9)


def test_reverse_side_shades_like_front_side():
    env = EnvMap.sky(sun_direction=[0.3, -0.8, 0.5], rng=np.random.default_rng(1))
    n = np.array([[0.2, -0.9, 0.3]])
    n /= np.linalg.norm(n)
    v = n.copy()
    a = shade(n, v, albedo=[0.5, 0.5, 0.5], env=env)
    b = shade(-n, v, albedo=[0.5, 0.5, 0.5], env=env)
    assert np.allclose(a, b)


def test_specular_highlight_and_mirror_reflection():
    env = EnvMap.sky(sun_direction=[0.0, -0.7071, -0.7071])
    n = np.array([[0.0, -1.0, 0.0]])
    mirror_view = np.array([[0.0, -0.7071, 0.7071]])
    off_view = np.array([[0.7071, -0.7071, 0.0]])
    hi = shade(n, mirror_view, albedo=0.1, env=env, specular=0.04, roughness=0.2)
    lo = shade(n, off_view, albedo=0.1, env=env, specular=0.04, roughness=0.2)
    assert hi.sum() > 3 * lo.sum()
    # A chrome mirror reflects the map: looking down at it we see the sky above.
    chrome = shade(
        n, np.array([[0.0, -1.0, 0.0]]), albedo=0.0, env=env, specular=1.0, roughness=0.02, sun_visibility=0.0
    )
    assert np.allclose(chrome, env.radiance(np.array([[0.0, -1.0, 0.0]])), rtol=0.05)


def test_from_latlong_finds_sun_and_srgb_round_trip():
    img = np.full((16, 32, 3), 40, np.uint8)
    img[3, 20] = 255
    env = EnvMap.from_latlong(img)
    assert np.allclose(env.sun_direction, latlong_directions(16, 32)[3, 20])
    x = np.arange(256, dtype=np.uint8).reshape(-1, 1).repeat(3, 1)
    assert np.array_equal(linear_to_srgb(srgb_to_linear(x)), x)


def test_bad_map_shape_is_rejected():
    with pytest.raises(ValueError, match="lat-long"):
        EnvMap(np.zeros((16, 16, 3), np.float32), [0, -1, 0], [1, 1, 1])
