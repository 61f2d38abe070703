"""Tests of pipeline.simulate.render: grid, ray casting, cast shadows, shading, sensor."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.selenography import R_MOON_KM
from pipeline.simulate import render

C = np.array([1.0, 0.0, 0.0])                  # 0N 0E
EL = np.radians(10.0)
SUN = np.array([np.sin(EL), np.cos(EL), 0.0])   # Sun in the east, 10 deg up


def grid_km(half_km=20.0, step_km=0.1, sun=SUN):
    return render.make_grid(C, sun, half_extent=(half_km / R_MOON_KM,) * 2,
                            step=step_km / R_MOON_KM)


def xy_km(g):
    x, y = g.coords()
    return np.meshgrid(x * R_MOON_KM, y * R_MOON_KM)


def test_grid_axes_follow_the_sun():
    g = grid_km()
    assert np.allclose(g.e1, [0, 1, 0]) and np.allclose(g.e2, [0, 0, 1])
    assert np.allclose(np.cross(g.e1, g.e2), g.centre)
    d = g.directions()
    assert d.shape == g.shape + (3,)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)
    x, y = g.to_gnomonic(d[5, 7])
    col, row = g.to_index(x, y)
    assert col == pytest.approx(7) and row == pytest.approx(5)
    zen = render.make_grid(C, C, half_extent=(1e-3, 1e-3), step=1e-4)   # Sun at the zenith
    assert np.allclose(zen.e1, [0, 0, 1])


def test_bilinear():
    a = np.arange(12.0).reshape(3, 4)
    out = render.bilinear(a, np.array([0.0, 1.5, 3.0, 3.5]), np.array([0.0, 0.5, 2.0, 1.0]))
    np.testing.assert_allclose(out[:3], [0.0, 3.5, 11.0])
    assert np.isnan(out[3])


def test_rays_on_a_bare_sphere_match_the_analytic_intersection():
    g = grid_km()
    h = np.zeros(g.shape)
    rng = np.random.default_rng(0)
    origin = C * (R_MOON_KM + 100.0) + np.array([0.0, -30.0, 10.0])
    target = (C + rng.uniform(-0.008, 0.008, (200, 3)) * [0, 1, 1]) * R_MOON_KM
    dirs = target - origin
    o = np.broadcast_to(origin, dirs.shape)
    col, row, t = render.cast_rays(g, h, o, dirs)
    dn = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    b = np.einsum("ij,ij->i", o, dn)
    t_exact = -b - np.sqrt(b * b - (origin @ origin - R_MOON_KM**2))
    np.testing.assert_allclose(t, t_exact, atol=1e-4)      # 0.1 m
    hit = o + t[:, None] * dn
    gx, gy = g.to_gnomonic(hit)
    c2, r2 = g.to_index(gx, gy)
    np.testing.assert_allclose(col, c2, atol=1e-6)
    np.testing.assert_allclose(row, r2, atol=1e-6)


def test_oblique_ray_is_stopped_by_a_ridge():
    g = grid_km()
    X, Y = xy_km(g)
    h = 4.0 * np.exp(-0.5 * (X / 0.5) ** 2)               # 4 km ridge along north-south at x=0
    origin = C * (R_MOON_KM + 50.0) + np.array([0.0, -60.0, 0.0])   # west of the ridge
    behind = (C + np.array([0.0, 3.0, 0.0]) / R_MOON_KM) * R_MOON_KM  # 3 km east of it
    d = (behind - origin)[None]
    col, row, t = render.cast_rays(g, h, origin[None], d)
    x_hit = (g.x0 + col[0] * g.step) * R_MOON_KM
    assert -1.5 < x_hit < 0.5                              # on the ridge's west face
    assert t[0] < np.linalg.norm(d) - 1.0
    for tile in (0, 4):                                    # the coarse level changes nothing
        c_t, _, t_t = render.cast_rays(g, h, origin[None], d, tile=tile)
        assert c_t[0] == pytest.approx(col[0], abs=0.05)


def test_rays_that_miss_give_nan():
    g = grid_km()
    o = np.array([[R_MOON_KM + 100.0, 0.0, 0.0]])
    d = np.array([[1.0, 0.0, 0.0]])                        # looking away
    col, row, t = render.cast_rays(g, np.zeros(g.shape), o, d)
    assert np.isnan(col[0]) and np.isnan(t[0])
    with pytest.raises(ValueError):
        render.cast_rays(g, np.zeros(g.shape), o, np.ones((2, 3)))


def test_cast_shadow_of_a_wall_has_the_length_height_over_tan_elevation():
    g = grid_km(half_km=15.0, step_km=0.05)
    X, _ = xy_km(g)
    h = np.where(np.abs(X) < 0.2, 1.0, 0.0)               # 1 km high, 0.4 km thick wall
    pos = render.surface_positions(g, h)
    lit = render.cast_shadows(g, pos, SUN)
    row = lit[g.shape[0] // 2]
    x = X[0]
    shadow = x[(row < 0.5) & (x < -0.2)]
    length = -0.2 - shadow.min()
    assert length == pytest.approx(1.0 / np.tan(EL), abs=0.1)   # 5.67 km (curvature: < 0.01)
    assert np.all(row[x > 0.3] == 1.0)                      # nothing sunward is shadowed


def test_shade_lambert_on_a_flat_sphere():
    g = grid_km(half_km=2.0, step_km=0.1)
    rad, ang = render.shade(g, np.zeros(g.shape), np.full(g.shape, 0.2), SUN,
                            C * (R_MOON_KM + 100.0), model="lambert")
    mid = g.shape[0] // 2
    assert ang["cos_i"][mid, mid] == pytest.approx(np.sin(EL), abs=1e-4)
    assert rad[mid, mid] == pytest.approx(0.2 * np.sin(EL), rel=1e-3)
    assert rad.dtype == np.float32


def test_apply_sensor_is_seeded_and_quantised():
    img = np.linspace(0, 0.1, 64 * 64).reshape(64, 64)
    a, info = render.apply_sensor(img, rng=np.random.default_rng(3), bits=12)
    b, _ = render.apply_sensor(img, rng=np.random.default_rng(3), bits=12)
    c, _ = render.apply_sensor(img, rng=np.random.default_rng(4), bits=12)
    assert a.dtype == np.uint16 and a.max() <= 4095 and np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert info["gain_e_per_dn"] == pytest.approx(20000.0 / 4095)
    a8, _ = render.apply_sensor(img, rng=np.random.default_rng(3), bits=8)
    assert a8.dtype == np.uint8
    assert np.corrcoef(a8.ravel(), img.ravel())[0, 1] > 0.99


def test_draw_fiducials():
    img = np.zeros((50, 60), np.uint8)
    out = render.draw_fiducials(img, [[10.5, 20.5]], size_px=3)
    assert out[20, 10] == 255 and out[20, 7] == 255 and out[17, 10] == 255
    assert out[20, 15] == 0 and img.max() == 0


def test_non_uniform_grid_casts_like_a_uniform_one():
    step = 0.1 / R_MOON_KM
    xs = render.variable_axis(-20 / R_MOON_KM, 20 / R_MOON_KM,
                              lambda x: step * (1.0 + 2.0 * max(x * R_MOON_KM, 0) / 20.0))
    ys = np.linspace(-20, 20, 201) / R_MOON_KM
    g = render.make_grid_axes(C, SUN, xs, ys)
    assert not g.uniform and g.shape == (201, xs.size)
    col, row = g.to_index(xs[[0, 7, -1]], ys[[0, 5, -1]])
    np.testing.assert_allclose(col, [0, 7, xs.size - 1])
    np.testing.assert_allclose(row, [0, 5, 200])
    kx, _ = g.cell_km()
    assert kx[-1] > 2.5 * kx[0]
    X, Y = np.meshgrid(xs * R_MOON_KM, ys * R_MOON_KM)
    h = 1.0 * np.exp(-0.5 * ((X - 5.0) ** 2 + Y**2) / 2.0**2)      # hill at x = 5 km
    origin = C * (R_MOON_KM + 60.0) + np.array([0.0, -40.0, 0.0])
    target = (C + np.array([0.0, 8.0, 0.5]) / R_MOON_KM) * R_MOON_KM
    d = (target - origin)[None]
    c_n, r_n, t_n = render.cast_rays(g, h, origin[None], d)
    gu = grid_km()
    Xu, Yu = xy_km(gu)
    hu = 1.0 * np.exp(-0.5 * ((Xu - 5.0) ** 2 + Yu**2) / 2.0**2)
    _, _, t_u = render.cast_rays(gu, hu, origin[None], d)
    assert t_n[0] == pytest.approx(t_u[0], abs=0.02)                 # 20 m along the ray
