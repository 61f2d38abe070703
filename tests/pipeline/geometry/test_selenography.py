"""Tests of pipeline.geometry.selenography: sphere coordinates, the seed's units, octants, PA/ME."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.geometry import selenography as sg


def _random_points(n, seed=0):
    rng = np.random.default_rng(seed)
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
    lon = rng.uniform(-180, 180, n)
    h = rng.uniform(-10, 200, n)
    # the awkward ones: poles, the dateline from both sides, 0E, 360E
    lat = np.concatenate([lat, [90, -90, 0, 0, 0, 0, 45, -45, 89.9999999]])
    lon = np.concatenate([lon, [0, 0, 180, -180, 179.9999999, -179.9999999, 0, 360, 12.0]])
    h = np.concatenate([h, np.zeros(9)])
    return lat, lon, h


def test_round_trip_latlon_xyz():
    lat, lon, h = _random_points(10000)
    xyz = sg.latlon_to_xyz(lat, lon, h)
    assert xyz.shape == (lat.size, 3)
    lat2, lon2, h2 = sg.xyz_to_latlon(xyz)
    np.testing.assert_allclose(lat2, lat, atol=1e-9)
    np.testing.assert_allclose(h2, h, atol=1e-9)
    # longitude: compare on the circle (wrap), and not at the poles where it is undefined
    off_pole = np.abs(lat) < 90
    dlon = sg.wrap_lon_deg(lon2 - lon)[off_pole]
    np.testing.assert_allclose(dlon, 0.0, atol=1e-9)
    assert np.all((lon2 >= -180) & (lon2 < 180))
    # and the points themselves agree to well under a millimetre
    np.testing.assert_allclose(sg.latlon_to_xyz(lat2, lon2, h2), xyz, atol=1e-9)


def test_radius_is_the_iau_sphere():
    xyz = sg.latlon_to_xyz(10.0, 20.0)
    assert np.linalg.norm(xyz) == pytest.approx(1737.4, abs=1e-12)
    assert sg.R_MOON_KM == 1737.4 and sg.SEED_UNIT_RADIUS_KM == 1738.1


def test_axes_of_me_frame():
    np.testing.assert_allclose(sg.latlon_to_xyz(0, 0), [1737.4, 0, 0], atol=1e-9)
    np.testing.assert_allclose(sg.latlon_to_xyz(0, 90), [0, 1737.4, 0], atol=1e-9)
    np.testing.assert_allclose(sg.latlon_to_xyz(90, 33), [0, 0, 1737.4], atol=1e-9)
    # 0..360 input: 270E is 90W
    np.testing.assert_allclose(sg.latlon_to_xyz(0, 270), sg.latlon_to_xyz(0, -90), atol=1e-9)


def test_broadcasting_and_shapes():
    xyz = sg.latlon_to_xyz(np.zeros((4, 1)), np.linspace(0, 90, 5), 1.0)
    assert xyz.shape == (4, 5, 3)
    lat, lon, h = sg.xyz_to_latlon(xyz)
    assert lat.shape == lon.shape == h.shape == (4, 5)
    assert sg.octant(xyz).shape == (4, 5)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        sg.xyz_to_latlon(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="lat_deg"):
        sg.latlon_to_xyz(91.0, 0.0)


def test_wrap_lon():
    got = sg.wrap_lon_deg([0, 90, 180, 270, 359.5, 360, 540, -180, -181, 720.25])
    np.testing.assert_allclose(got, [0, 90, -180, -90, -0.5, 0, -180, -180, 179, 0.25])
    assert np.isnan(sg.wrap_lon_deg(np.nan))


def test_seed_eq1_known_values():
    r = sg.SEED_UNIT_RADIUS_KM
    # lat 0, lon 90 on the seed's own sphere: xi = 1, eta = 0, zeta = 0
    np.testing.assert_allclose(
        sg.xyz_to_seed(sg.latlon_to_xyz(0, 90, radius_km=r)), [1, 0, 0], atol=1e-12
    )
    # lat 30N, lon 60E at 1737.4 km, by hand:
    # xi = (1737.4/1738.1) sin60 cos30 = 0.99959726 * 0.75 = 0.74969795
    # eta = 0.99959726 * 0.5 = 0.49979863 ; zeta = 0.99959726 * cos60 cos30 = 0.43283831
    xez = sg.xyz_to_seed(sg.latlon_to_xyz(30.0, 60.0))
    np.testing.assert_allclose(xez, [0.74969795, 0.49979863, 0.43283831], atol=5e-9)
    # a far-side southern point in 0..360 input: lat -45, lon 225E (= 135W)
    k = 1737.4 / 1738.1
    c = np.sqrt(0.5)
    np.testing.assert_allclose(
        sg.xyz_to_seed(sg.latlon_to_xyz(-45.0, 225.0)), [-k * 0.5, -k * c, -k * 0.5], atol=1e-12
    )


def test_seed_round_trip_and_unit():
    lat, lon, h = _random_points(1000, seed=1)
    xyz = sg.latlon_to_xyz(lat, lon, h)
    for unit in (sg.SEED_UNIT_RADIUS_KM, sg.R_MOON_KM, 1.0):
        xez = sg.xyz_to_seed(xyz, unit_radius_km=unit)
        np.testing.assert_allclose(sg.seed_to_xyz(xez, unit_radius_km=unit), xyz, atol=1e-9)
    xez = sg.xyz_to_seed(xyz)
    np.testing.assert_allclose(xez[:, 0], xyz[:, 1] / 1738.1)  # xi = +y
    np.testing.assert_allclose(xez[:, 1], xyz[:, 2] / 1738.1)  # eta = +z
    np.testing.assert_allclose(xez[:, 2], xyz[:, 0] / 1738.1)  # zeta = +x
    with pytest.raises(ValueError):
        sg.xyz_to_seed(xyz, unit_radius_km=0.0)


@pytest.mark.parametrize(
    ("lat", "lon", "expected"),
    [
        (10, 45, 1), (10, 135, 2), (10, -135, 3), (10, -45, 4),
        (-10, 45, 5), (-10, 135, 6), (-10, -135, 7), (-10, -45, 8),
        (10, 225, 3), (-10, 315, 8),  # 0..360 input
    ],
)
def test_octant_numbering(lat, lon, expected):
    assert sg.octant(sg.latlon_to_xyz(lat, lon)) == expected


def test_octant_signs_and_sides():
    signs = {1: (1, 1, 1), 2: (-1, 1, 1), 3: (-1, -1, 1), 4: (1, -1, 1),
             5: (1, 1, -1), 6: (-1, 1, -1), 7: (-1, -1, -1), 8: (1, -1, -1)}
    pts = np.array([signs[k] for k in range(1, 9)], dtype=float)
    np.testing.assert_array_equal(sg.octant(pts), np.arange(1, 9))
    # octant 1 contains the sub-Earth direction slightly north-east; 3 the far side
    assert sg.octant(sg.latlon_to_xyz(5, 5)) == 1
    assert sg.octant(sg.latlon_to_xyz(5, 185)) == 3
    assert sg.octant(np.array([np.nan, 1, 1])) == 0


def test_great_circle_and_chord_consistent():
    lat1, lon1, _ = _random_points(5000, seed=3)
    lat2, lon2, _ = _random_points(5000, seed=4)
    d = sg.great_circle_km(lat1, lon1, lat2, lon2)
    c = sg.chord_km(sg.latlon_to_xyz(lat1, lon1), sg.latlon_to_xyz(lat2, lon2))
    r = sg.R_MOON_KM
    np.testing.assert_allclose(c, 2 * r * np.sin(d / (2 * r)), atol=1e-9)
    assert np.all((d >= 0) & (d <= np.pi * r + 1e-9))
    # quarter circle, antipodes, tiny separations, across the dateline
    assert sg.great_circle_km(0, 0, 0, 90) == pytest.approx(np.pi / 2 * r)
    assert sg.great_circle_km(0, 0, 0, 180) == pytest.approx(np.pi * r)
    assert sg.great_circle_km(0, 179.5, 0, -179.5) == pytest.approx(np.radians(1) * r)
    assert sg.great_circle_km(0, 0, 1e-7, 0) == pytest.approx(np.radians(1e-7) * r, rel=1e-6)


def test_pa_me_rotation_properties():
    for eph in sg.PA_TO_ME_ANGLES_ARCSEC:
        m = sg.me_from_pa_rotation(ephemeris=eph)
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(m) == pytest.approx(1.0, abs=1e-14)
        # about 0.02 deg, as CONVENTIONS says
        angle = np.degrees(np.arccos(np.clip((np.trace(m) - 1) / 2, -1, 1)))
        assert 0.015 < angle < 0.03
    x = np.random.default_rng(5).normal(size=(100, 3))
    np.testing.assert_allclose(sg.me_to_pa(sg.pa_to_me(x)), x, atol=1e-14)
    with pytest.raises(ValueError, match="ephemeris"):
        sg.me_from_pa_rotation(ephemeris="DE999")


def test_pa_me_small_angle_signs_de421():
    # X_me = M X_pa with M ~ I - [w]x, w = -(0.30, 78.56, 67.92) arcsec about (x, y, z)
    m = sg.me_from_pa_rotation()
    a = np.pi / 180 / 3600
    assert m[0, 1] == pytest.approx(-67.92 * a, rel=1e-3)
    assert m[0, 2] == pytest.approx(78.56 * a, rel=1e-3)
    assert m[1, 2] == pytest.approx(-0.30 * a, rel=2e-2)


# BodyRotation constant (PA -> ME) matrix of the spiceinit'ed ISIS cubes AS15-M-0297/0298_crop.cub,
# row-major, as geometry_summary.json gives it (checked against that file below).
ISIS_APOLLO15_PA_TO_ME = np.array([
    0.99999987852709, -0.000309789127116553, 0.000383375135592436,
    0.000309789421617701, 0.999999952015, -7.08797549693787e-07,
    -0.000383374897618408, 8.27563025111877e-07, 0.9999999265115,
]).reshape(3, 3)


def test_pa_me_matches_isis_matrix_without_shared_data():
    np.testing.assert_allclose(
        sg.me_from_pa_rotation(ephemeris="DE403"), ISIS_APOLLO15_PA_TO_ME, atol=1e-13
    )
    assert np.abs(sg.me_from_pa_rotation() - ISIS_APOLLO15_PA_TO_ME).max() > 1e-5


def test_pa_me_matches_isis_cube_tables(shared_data):
    """The ISIS Apollo 15 cubes carry the PA->ME constant rotation (BodyRotation table)."""
    summary = json.loads(
        (shared_data / "images/apollo15_metric/geometry_summary.json").read_text()
    )
    for cube in summary.values():
        s = np.array(cube["body_constant_rotation_PA_to_ME_3x3_rowmajor"]).reshape(3, 3)
        np.testing.assert_array_equal(s, ISIS_APOLLO15_PA_TO_ME)
        # the cubes were spiceinit'ed with the DE403 lunar frame kernel: exact match
        np.testing.assert_allclose(sg.me_from_pa_rotation(ephemeris="DE403"), s, atol=1e-13)
        # DE421 differs from it by about 4 arcsec (about 34 m on the surface)
        d = sg.me_from_pa_rotation() @ s.T
        angle_arcsec = np.degrees(np.linalg.norm([d[2, 1], d[0, 2], d[1, 0]])) * 3600
        assert 3.5 < angle_arcsec < 4.5
