"""Tests of pipeline.science.idw and ``selenofix heights``."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from pipeline.geometry.selenography import latlon_to_xyz
from pipeline.science.idw import (
    choose_p_loo,
    idw_height,
    idw_weights,
    loo_rms,
    power_grid,
    select_reference,
)
from tests.conftest import REPO

UNIFIED = REPO / "data" / "catalogue" / "unified.parquet"
LDEM4 = REPO / "data" / "dem" / "LDEM_4.LBL"


def _cloud(rng, n=60, lat0=10.0, lon0=20.0, spread=2.0):
    lat = lat0 + rng.uniform(-spread, spread, n)
    lon = lon0 + rng.uniform(-spread, spread, n)
    xyz = latlon_to_xyz(lat, lon)
    h = 1.5 * np.sin(np.radians(lat) * 40) + 0.5 * np.cos(np.radians(lon) * 30) \
        + rng.normal(0, 0.1, n)
    return xyz, h


def test_weights_sum_to_one_and_handle_zero_distance():
    w = idw_weights(np.array([[1.0, 2.0, 4.0], [0.0, 3.0, 0.0]]), p=2)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    np.testing.assert_allclose(w[0], np.array([1, 1 / 4, 1 / 16]) / (1 + 1 / 4 + 1 / 16))
    np.testing.assert_allclose(w[1], [0.5, 0, 0.5])
    big = idw_weights(np.array([1e-3, 1e3]), p=60)  # would overflow unscaled
    assert np.all(np.isfinite(big)) and big[0] == pytest.approx(1.0)
    np.testing.assert_allclose(idw_weights(np.array([1.0, 5.0]), p=0), [0.5, 0.5])
    with pytest.raises(ValueError):
        idw_weights(np.array([-1.0]), p=1)


def test_weights_of_many_powers_are_those_of_one_power_at_a_time():
    """An array of K powers gives (K, ..., N) weights, each exactly (to the bit) the weights
    of that power alone, with zero distances, unused slots and p = 1 (NumPy's 1/x fast path)
    among them; the leave-one-out curve built on it (``_loo_rms_curve``, K powers at once,
    in blocks) equals loo_rms power by power, with a NaN height and a duplicate point."""
    from pipeline.science import idw

    rng = np.random.default_rng(5)
    d = np.abs(rng.normal(size=(4, 6, 30)))
    d[0, 1, 3] = 0.0
    d[1, 2, :5] = np.inf
    powers = np.array([0.0, 0.5, 1.0, 2.25, 6.0])
    w = idw_weights(d, p=powers)
    assert w.shape == (5, 4, 6, 30)
    for k, p in enumerate(powers):
        np.testing.assert_array_equal(w[k], idw_weights(d, p=float(p)))
    ref, h = _cloud(rng, n=35)
    ref[1] = ref[0]
    h[4] = np.nan
    grid = idw.DEFAULT_P_GRID
    curve = idw._loo_rms_curve(ref, h, grid)
    np.testing.assert_array_equal(curve, [loo_rms(ref, h, p=float(p)) for p in grid])
    old_block = idw._CURVE_BLOCK
    try:  # one power per block: the same curve
        idw._CURVE_BLOCK = 1
        np.testing.assert_array_equal(idw._loo_rms_curve(ref, h, grid), curve)
    finally:
        idw._CURVE_BLOCK = old_block
    for bad in (np.zeros((2, 2)), np.zeros(0), np.array([1.0, -1.0]), float("nan")):
        with pytest.raises(ValueError):
            idw_weights(d, p=bad)


def test_idw_height_equals_direct_computation():
    rng = np.random.default_rng(1)
    ref, h = _cloud(rng)
    pts = latlon_to_xyz(10 + rng.uniform(-1, 1, 5), 20 + rng.uniform(-1, 1, 5))
    for p in (0.5, 2.0, 3.7):
        est = idw_height(pts, ref, h, p=p)
        for k in range(len(pts)):
            d = np.linalg.norm(ref - pts[k], axis=1)
            w = d**-p / np.sum(d**-p)
            assert est.h_km[k] == pytest.approx(np.sum(w * h), rel=1e-12)
            assert est.sigma_km[k] == pytest.approx(np.sqrt(np.sum(w * (h - w @ h) ** 2)))
            assert est.n_ref[k] == len(ref)
    # with a selection radius only the objects inside count (sphere and cube)
    r_km = 40.0
    for shape in ("sphere", "cube"):
        est = idw_height(pts, ref, h, p=2.0, radius_km=r_km, shape=shape)
        for k in range(len(pts)):
            sel = select_reference(pts[k], ref, radius_km=r_km, shape=shape)
            if len(sel) == 0:
                assert np.isnan(est.h_km[k])
                continue
            d = np.linalg.norm(ref[sel] - pts[k], axis=1)
            w = d**-2 / np.sum(d**-2)
            assert est.h_km[k] == pytest.approx(np.sum(w * h[sel]), rel=1e-12)
            assert est.n_ref[k] == len(sel)
    # the cube holds the sphere
    assert len(select_reference(pts[0], ref, radius_km=r_km, shape="cube")) >= \
        len(select_reference(pts[0], ref, radius_km=r_km, shape="sphere"))


def test_chosen_p_equals_brute_force_leave_one_out():
    rng = np.random.default_rng(2)
    ref, h = _cloud(rng, n=40)
    grid = np.arange(0.5, 6.01, 0.5)
    choice = choose_p_loo(ref, h, p_grid=grid)
    brute = []
    for p in grid:
        err = []
        for i in range(len(ref)):
            others = np.delete(np.arange(len(ref)), i)
            d = np.linalg.norm(ref[others] - ref[i], axis=1)
            w = d**-p / np.sum(d**-p)
            err.append(h[i] - w @ h[others])
        brute.append(np.sqrt(np.mean(np.square(err))))
    np.testing.assert_allclose(choice.rms_grid_km, brute, rtol=1e-10)
    assert choice.p == grid[int(np.argmin(brute))]
    assert choice.rms_km == pytest.approx(min(brute))
    assert loo_rms(ref, h, p=choice.p) == pytest.approx(choice.rms_km)
    # and the estimate with the chosen p is the direct weighted mean with that p
    pt = latlon_to_xyz(10.3, 19.8)
    d = np.linalg.norm(ref - pt, axis=1)
    w = d**-choice.p / np.sum(d**-choice.p)
    assert idw_height(pt, ref, h, p=choice.p).h_km[0] == pytest.approx(w @ h)


def test_loo_needs_two_objects_and_checks_shapes():
    assert np.isnan(loo_rms(np.zeros((1, 3)), np.zeros(1), p=2))
    assert np.isnan(choose_p_loo(np.zeros((1, 3)), np.zeros(1)).p)
    with pytest.raises(ValueError):
        idw_height(np.zeros((2, 3)), np.zeros((3, 3)), np.zeros(2), p=1)
    with pytest.raises(ValueError):
        select_reference(np.zeros(3), np.zeros((3, 3)), radius_km=1.0, shape="ball")


def test_cli_heights_real_point(tmp_path, capsys):
    from pipeline.cli.main import main

    out = tmp_path / "sel.csv"
    assert main(["heights", "--lat", "36.0", "--lon", "103.0", "--radius", "0.02", "--unit", "R",
                 "--out", str(out), "--format", "json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["n_ref"] >= 10 and res["octant"] == 2
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == res["n_ref"]
    w = np.array([float(r["weight"]) for r in rows])
    h = np.array([float(r["h_km"]) for r in rows])
    d = np.array([float(r["distance_km"]) for r in rows])
    assert w.sum() == pytest.approx(1.0, abs=1e-5)
    p = res["P"]
    np.testing.assert_allclose(w, d**-p / np.sum(d**-p), atol=2e-6)
    assert res["H_N_km"] == pytest.approx(w @ h, abs=1e-3)
    assert res["delta_km"] == pytest.approx(res["H_km"] - res["H_N_km"])
    assert abs(res["delta_km"]) < 2.0  # LOLA heights of crater centres vs LOLA at the point
    # the seed's Kaguya limits refuse a point beyond 174 deg
    assert main(["heights", "--lat", "0", "--lon", "178", "--lon-limit", "174"]) == 2
    assert main(["heights", "--lat", "0", "--lon", "0", "--p", "x"]) == 2


def test_loo_curve_equals_idw_height_left_one_out():
    """choose_p_loo computes the distances once for the whole grid: each point of its curve
    equals the leave-one-out RMS from idw_height itself, to the last bit (a NaN height and
    two coinciding objects included)."""
    rng = np.random.default_rng(5)
    ref = rng.normal(0.0, 40.0, (30, 3)) + [1737.4, 0.0, 0.0]
    ref[1] = ref[0]
    h = rng.normal(0.0, 1.0, 30)
    h[7] = np.nan
    grid = np.arange(0.5, 6.01, 0.25)
    curve = choose_p_loo(ref, h, p_grid=grid).rms_grid_km
    for q, r in zip(grid, curve, strict=True):
        err = h - idw_height(ref, ref, h, p=q, exclude_self=True).h_km
        assert r == np.sqrt(np.mean(err[np.isfinite(err)] ** 2))


def test_power_grid_is_rounded_inclusive_and_bounded():
    assert power_grid(0.5, 6.0, 0.25).tolist() == np.round(np.arange(0.5, 6.01, 0.25), 2).tolist()
    assert power_grid(0.0, 0.3, 0.1).tolist() == [0.0, 0.1, 0.2, 0.3]  # not 0.30000000000000004
    assert power_grid(2.0, 2.0, 1.0).tolist() == [2.0]
    assert power_grid(0.0, 9.999, 0.001).size == 10_000
    for bad in ((3.0, 1.0, 1.0), (-1.0, 2.0, 1.0), (0.0, np.inf, 1.0), (0.0, 1.0, 0.0),
                (0.0, 1.0, np.nan)):
        with pytest.raises(ValueError, match="need 0 <= start <= stop"):
            power_grid(*bad)
    with pytest.raises(ValueError, match="makes 1000000001 powers, over 10000"):
        power_grid(0.0, 1e9, 1.0)  # refused before the 8 GB array is made
