"""Tests of pipeline.catalogue.regional_offsets: the regional offset field of a catalogue."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.catalogue import regional_offsets as ro
from pipeline.catalogue.catalogue import load_catalogue


def _points(rng, n, lat_max=60.0):
    """Uniform points on the sphere's band |lat| <= lat_max (deg)."""
    z = rng.uniform(-np.sin(np.radians(lat_max)), np.sin(np.radians(lat_max)), n)
    return np.degrees(np.arcsin(z)), rng.uniform(-180.0, 180.0, n)


def _plateau(lat, lon):
    """A known field like LROC's: 0.3 km east over 120-180 E (edges 2 deg wide), 0 elsewhere;
    0.07 km south everywhere."""
    edge = 1.0 / (1.0 + np.exp(-(lon - 120.0) / 2.0)) / (1.0 + np.exp(-(180.0 - lon) / 2.0))
    return np.column_stack([0.3 * edge, np.full(lat.size, -0.07)])


def test_east_north_and_shift_are_inverse():
    lat = np.array([0.0, 45.0, -59.0, 10.0])
    lon = np.array([179.999, -180.0, 30.0, -0.001])
    en = np.array([[0.5, -0.2], [-0.3, 0.1], [0.0, 0.4], [0.2, 0.0]])
    lat2, lon2 = ro.shift_latlon(lat, lon, en)
    assert np.all((lon2 >= -180) & (lon2 < 180))
    np.testing.assert_allclose(ro.east_north_km(lat, lon, lat2, lon2), en, atol=1e-4)
    with pytest.raises(ValueError):
        ro.shift_latlon(lat, lon, en[:2])
    with pytest.raises(ValueError):
        ro.east_north_km(lat, lon, lat2[:2], lon2[:2])


def test_field_recovers_a_regional_offset_and_drops_the_mismatches():
    rng = np.random.default_rng(3)
    n = 5000
    lat, lon = _points(rng, n)
    d = rng.uniform(5.0, 20.0, n)
    sig = 0.02 * d  # 0.1-0.4 km per axis, as IAU against LROC
    y = _plateau(lat, lon) + rng.normal(size=(n, 2)) * sig[:, None]
    bad = rng.choice(n, 90, replace=False)  # 3 % mismatched craters, 1.5-3 km off
    y[bad] += rng.choice([-1, 1], (90, 2)) * rng.uniform(1.5, 3.0, (90, 2))
    fld = ro.fit_offset_field(lat, lon, y, sig)
    # east: a regional part, no global mean; north: the global mean and no regional part
    assert fld.prior_sd_km[0] > 0 and fld.mean_km[1] == pytest.approx(-0.07, abs=0.01)
    assert fld.n_clipped >= 85  # nearly every mismatch, few good ones
    assert fld.n_clipped <= 90 + 0.01 * n
    qlat, qlon = _points(np.random.default_rng(4), 400, lat_max=55.0)
    got, se = fld(qlat, qlon)
    err = got - _plateau(qlat, qlon)
    assert np.sqrt(np.mean(err ** 2)) < 0.05  # km, against a 0.3 km plateau
    inner = (qlon > 130) & (qlon < 170) | (qlon > -50) & (qlon < 110)  # away from the edges
    assert np.sqrt(np.mean(err[inner] ** 2)) < 0.03
    assert np.all(se[:, 0] > 0)
    # inside the plateau and far from it
    (c, far), _ = fld(np.array([-20.0, 0.0]), np.array([150.0, 30.0]))
    assert c[0] == pytest.approx(0.3, abs=0.04) and abs(far[0]) < 0.03
    assert c[1] == pytest.approx(-0.07, abs=0.02)


def test_no_field_where_there_is_none():
    rng = np.random.default_rng(5)
    n = 2000
    lat, lon = _points(rng, n)
    sig = np.full(n, 0.2)
    fld = ro.fit_offset_field(lat, lon, rng.normal(size=(n, 2)) * 0.2, sig)
    got, _ = fld(*_points(np.random.default_rng(6), 300))
    assert np.sqrt(np.mean(got ** 2)) < 0.005  # km, where each observation is 0.2 km noise
    # no observation at all: no field
    empty = ro.fit_offset_field(np.zeros(0), np.zeros(0), np.zeros((0, 2)), np.zeros(0))
    assert empty.is_zero
    assert np.all(empty(np.array([0.0]), np.array([0.0]))[0] == 0)


def test_fit_checks_its_inputs():
    with pytest.raises(ValueError):
        ro.fit_offset_field(np.zeros(3), np.zeros(3), np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ValueError):
        ro.fit_offset_field(np.zeros(3), np.zeros(3), np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError):
        ro.fit_offset_field(np.zeros(3), np.zeros(3), np.full((3, 2), np.nan), np.ones(3))


def test_shipped_catalogue_lroc_rows_agree_with_the_iau_gazetteer_over_120_180_east():
    # the shipped catalogue's LROC rows are corrected; their members keep the LROC file's
    # own positions, so the IAU members give the offset before and after the correction
    cat = load_catalogue()
    src = cat.column("source")
    mt = cat.members_table()
    row = mt.column("row").to_numpy()
    ms = np.asarray(mt.column("source").to_pylist(), dtype=object)
    mlat, mlon = mt.column("lat_deg").to_numpy(), mt.column("lon_deg").to_numpy()
    band = (src == "lroc") & (cat.column("lon_deg") >= 120.0) & (cat.column("lon_deg") < 180.0)
    own, iau = (ms == "lroc") & band[row], (ms == "iau2015") & band[row]
    both, i_own, i_iau = np.intersect1d(row[own], row[iau], return_indices=True)
    ia = (mlat[iau][i_iau], mlon[iau][i_iau])
    before = ro.east_north_km(mlat[own][i_own], mlon[own][i_own], *ia)
    after = ro.east_north_km(cat.column("lat_deg")[both], cat.column("lon_deg")[both], *ia)
    assert len(before) > 150
    assert np.median(before[:, 0]) > 0.2  # km: LROC's regional error, as measured
    assert abs(np.median(after[:, 0])) < 0.08
    shift = np.column_stack([cat.column("shift_east_km"), cat.column("shift_north_km")])
    assert np.all(shift[src != "lroc"] == 0) and np.all(np.abs(shift) < 0.5)


def test_cross_validation_leaves_a_crater_out_with_its_twins():
    # no field, but every crater of this catalogue is seen by two references, so its own
    # error (0.3 km, much larger than the references' 0.05 km) is in both observations:
    # left out one at a time, each is "predicted" by its twin at distance 0
    rng = np.random.default_rng(8)
    n = 1500
    lat, lon = _points(rng, n)
    own = rng.normal(size=(n, 2)) * 0.3
    y = np.repeat(own, 2, axis=0) + rng.normal(size=(2 * n, 2)) * 0.05
    la, lo = np.repeat(lat, 2), np.repeat(lon, 2)
    sig = np.full(2 * n, np.hypot(0.3, 0.05))
    leaky = ro.fit_offset_field(la, lo, y, sig)
    fair = ro.fit_offset_field(la, lo, y, sig, groups=np.repeat(np.arange(n), 2))
    q = _points(np.random.default_rng(9), 300)
    assert leaky.prior_sd_km[0] > 0 and leaky.length_scale_deg[0] == 1.0  # fits the twins
    assert np.sqrt(np.mean(fair(*q)[0] ** 2)) < 0.01  # km: no field
    with pytest.raises(ValueError):
        ro.fit_offset_field(la, lo, y, sig, groups=np.arange(3))
