"""Tests of pipeline.science.harmonics and ``selenofix catalogue cof``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.science.harmonics import (
    cof_offset,
    fit_sh_grid,
    fit_sh_points,
    fit_sh_raster,
    legendre_bar,
    sh_design,
)
from tests.conftest import REPO

LDEM4 = REPO / "data" / "dem" / "LDEM_4.LBL"
UNIFIED = REPO / "data" / "catalogue" / "unified.parquet"
#: Smith et al. (2010), GRL 37, L18204: CoF - CoM from LOLA, km, ME x, y, z.
LOLA_COF_KM = np.array([-1.775, -0.731, 0.237])


def _grid(step):
    lat = np.arange(-90 + step / 2, 90, step)
    lon = np.arange(-180 + step / 2, 180, step)
    return lat, lon, *np.meshgrid(lat, lon, indexing="ij")


def test_legendre_normalisation_and_closed_forms():
    x = np.linspace(-1, 1, 7)
    p = legendre_bar(x, degree=3)
    c = np.sqrt(1 - x**2)
    np.testing.assert_allclose(p[0, 0], 1.0)
    np.testing.assert_allclose(p[1, 0], np.sqrt(3) * x, atol=1e-14)
    np.testing.assert_allclose(p[1, 1], np.sqrt(3) * c, atol=1e-14)  # no Condon-Shortley sign
    np.testing.assert_allclose(p[2, 0], np.sqrt(5) * (3 * x**2 - 1) / 2, atol=1e-14)
    np.testing.assert_allclose(p[2, 2], np.sqrt(15) / 2 * c**2, atol=1e-14)
    assert np.all(p[1, 2] == 0)
    # (1 / 4 pi) integral Ybar_i Ybar_j = delta_ij, by Gauss-Legendre x equal-step longitudes
    gx, gw = np.polynomial.legendre.leggauss(20)
    lon = np.arange(40) * 9.0
    lat2, lon2 = np.meshgrid(np.degrees(np.arcsin(gx)), lon, indexing="ij")
    a = sh_design(lat2.ravel(), lon2.ravel(), degree=4)
    wq = np.repeat(gw, len(lon)) * (2 * np.pi / len(lon))
    gram = (a * wq[:, None]).T @ a / (4 * np.pi)
    np.testing.assert_allclose(gram, np.eye(a.shape[1]), atol=1e-12)


def test_offset_sphere_gives_its_offset():
    lat, lon, la, lo = _grid(1.0)
    d = np.array([-1.775, -0.731, 0.237])
    u = np.stack([np.cos(np.radians(la)) * np.cos(np.radians(lo)),
                  np.cos(np.radians(la)) * np.sin(np.radians(lo)), np.sin(np.radians(la))], -1)
    # radius of a sphere of radius a centred at d, seen from the origin (exact, not linearised)
    a = 1737.0
    ud = u @ d
    r = ud + np.sqrt(a**2 - (d @ d) + ud**2)
    coef = fit_sh_grid(lat, lon, r - 1737.4, degree=4)
    off, sig = cof_offset(coef)
    assert sig is None
    np.testing.assert_allclose(off, d, atol=2e-4)
    assert coef.c[0, 0] + 1737.4 == pytest.approx(a, abs=2e-3)
    # a constant leaks nothing into the higher degrees (exact zone integrals)
    k = fit_sh_grid(lat, lon, np.full(la.shape, 1737.4), degree=6)
    assert np.max(np.abs(k.c[1:])) < 1e-9 and np.max(np.abs(k.s)) < 1e-9


def test_least_squares_points_recover_coefficients_within_sigma():
    rng = np.random.default_rng(2)
    n = 4000
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
    lon = rng.uniform(-180, 180, n)
    true = rng.normal(0, 1, 16)
    v = sh_design(lat, lon, degree=3) @ true + rng.normal(0, 0.5, n)
    coef = fit_sh_points(lat, lon, v, degree=3)
    off, sig = cof_offset(coef)
    # columns: C00 C10 C11 C20 ... then S11 ...; C11 is column 2, C10 column 1, S11 column 10
    t_off = np.sqrt(3) * np.array([true[2], true[10], true[1]])
    assert np.all(np.abs(off - t_off) < 4 * sig)
    assert coef.rms == pytest.approx(0.5, rel=0.05)
    with pytest.raises(ValueError):
        fit_sh_points(lat[:10], lon[:10], v[:10], degree=3)


def test_raster_fallback_for_grids_that_do_not_tile_the_sphere():
    # a GLD100-like grid: 0.4221 deg cells, 853 columns (360.07 deg), 426 rows (179.8 deg)
    step = 360.07 / 853
    lat = 89.79 - step * np.arange(426)
    lon = -179.97 + step * np.arange(853)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    d = np.array([-1.7, -0.7, 0.25])
    u = np.stack([np.cos(np.radians(la)) * np.cos(np.radians(lo)),
                  np.cos(np.radians(la)) * np.sin(np.radians(lo)), np.sin(np.radians(la))], -1)
    h = u @ d + 0.3 * np.sin(np.radians(la)) ** 2
    coef, method = fit_sh_raster(lat, lon, h, degree=4)
    assert method == "least-squares"
    np.testing.assert_allclose(cof_offset(coef)[0], d, atol=1e-3)
    lat1, lon1, la1, _ = _grid(2.0)
    _, m1 = fit_sh_raster(lat1, lon1, np.sin(np.radians(la1)), degree=2)
    assert m1 == "quadrature"


def test_ldem4_cof_matches_published_lola():
    from pipeline.geometry.dem import open_dem

    lat, lon, h = open_dem(LDEM4).grid()
    coef, method = fit_sh_raster(lat, lon, h, degree=10)
    off, _ = cof_offset(coef)
    assert method == "quadrature"
    assert np.all(np.abs(off - LOLA_COF_KM) < 0.05), off
    assert coef.c[0, 0] + 1737.4 == pytest.approx(1737.152, abs=0.002)  # PROVENANCE


def test_ulcn2005_matches_its_published_harmonic_model(shared_data):
    """The ULCN2005 cube against the degree-359 ULCN2005 shape model's degree-1 terms.

    C10 = 147.489 m, C11 = -985.036 m, S11 = -422.005 m, C00 = 1737025.8 m (4-pi normalised),
    as quoted from the "Degree 359 shape model of the Moon derived from the USGS Unified Lunar
    Control Network 2005" (bautforum.com/1426790-post21.html): an independent check of the
    normalisation and of eq. 9 (sqrt(3) factor, C11 -> x, S11 -> y, C10 -> z).
    """
    from pipeline.geometry.dem import open_dem

    lat, lon, h = open_dem(shared_data / "dem" / "ulcn2005_reduced.cub").grid()
    coef, _ = fit_sh_raster(lat, lon, h, degree=10)
    want = np.sqrt(3) * np.array([-985.036, -422.005, 147.489]) / 1000
    np.testing.assert_allclose(cof_offset(coef)[0], want, atol=0.01)
    assert coef.c[0, 0] + 1737.4 == pytest.approx(1737.0258, abs=0.01)


def test_cli_cof_json(capsys):
    from pipeline.cli.main import main

    assert main(["catalogue", "cof", "--dem", str(LDEM4), "--format", "json",
                 "--degree", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frame"] == "MOON_ME" and len(out["offset_km"]) == 3
    assert np.all(np.abs(np.array(out["offset_km"]) - LOLA_COF_KM) < 0.05)
    assert out["method"] == "quadrature"
    assert main(["catalogue", "cof", "--dem", str(REPO / "nope.lbl")]) == 2
    assert main(["catalogue", "cof", "--degree", "0"]) == 2
    for bad_bin in ("0", "1e-4", "7", "nan"):  # 1e-4 deg bins: a 47 TiB array
        assert main(["catalogue", "cof", "--catalogue", "--bin-deg", bad_bin]) == 2, bad_bin


def test_cli_cof_catalogue(capsys):
    from pipeline.cli.main import main

    assert main(["catalogue", "cof", "--catalogue", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    off = np.array(out["offset_km"])
    # crater centres sample the Moon unevenly and sit on crater floors: the offset is of the
    # right size and direction but not as exact as a DEM's (measured -1.63, -0.69, +0.31)
    assert np.linalg.norm(off - LOLA_COF_KM) < 0.4
    assert out["kind"] == "catalogue" and out["bin_coverage"] > 0.8
