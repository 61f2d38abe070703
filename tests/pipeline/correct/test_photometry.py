"""pipeline.correct.photometry: known values, limits, reciprocity, the WAC parameter table."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.correct import photometry as ph


def cosd(x):
    return np.cos(np.radians(x))


def test_lommel_seeliger_known_values():
    assert ph.lommel_seeliger(cosd(60), cosd(0)) == pytest.approx(2 * 0.5 / 1.5)
    assert ph.lommel_seeliger(1.0, 1.0) == pytest.approx(1.0)
    assert ph.lommel_seeliger(-0.1, 1.0) == 0.0          # Sun below the horizon
    assert ph.lommel_seeliger(0.5, -0.2) == 0.0          # camera below the horizon


def test_lunar_lambert_limits_and_broadcast():
    ci = cosd(np.array([0.0, 30.0, 60.0, 85.0]))
    ce = cosd(np.array([[0.0], [40.0]]))
    ll1 = ph.lunar_lambert(ci, ce, 30.0, L=1.0)
    assert ll1.shape == (2, 4)
    np.testing.assert_allclose(ll1, ph.lommel_seeliger(ci, ce))
    np.testing.assert_allclose(ph.lunar_lambert(ci, ce, 30.0, L=0.0), np.broadcast_to(ci, (2, 4)))
    with pytest.raises(ValueError):
        ph.lunar_lambert(np.ones(3), np.ones(4), 10.0)


def test_mcewen_L_decreases_with_phase():
    g = np.linspace(0, 100, 51)
    L = ph.mcewen_L(g)
    assert L[0] == pytest.approx(1.0)
    assert np.all(np.diff(L) < 0)
    assert ph.mcewen_L(60.0) == pytest.approx(1 - 0.019 * 60 + 0.242e-3 * 3600 - 1.46e-6 * 216000)


def test_photometric_angles():
    n = np.array([0.0, 0.0, 2.0])                        # need not be unit
    sun = np.array([np.sin(np.radians(60)), 0.0, np.cos(np.radians(60))])
    cam = np.array([0.0, 0.0, 5.0])
    ci, ce, g = ph.photometric_angles(n, sun, cam)
    assert ci == pytest.approx(0.5) and ce == pytest.approx(1.0) and g == pytest.approx(60.0)
    with pytest.raises(ValueError):
        ph.photometric_angles(np.ones((4, 2)), sun, cam)


def test_hapke_small_albedo_is_lommel_seeliger_times_phase_function():
    # Single scattering dominates as w -> 0: r = w/4 mu0/(mu0+mu) p(g), p = 1 for b = 0.
    p = ph.HapkeParams(w=1e-6, b=0.0, c=0.0, bc0=0.0, bs0=0.0, theta_deg=0.0)
    i = np.array([0.0, 20.0, 45.0, 70.0])
    e = np.array([10.0, 30.0, 5.0, 60.0])
    g = np.array([10.0, 40.0, 50.0, 100.0])
    r = ph.hapke(cosd(i), cosd(e), g, p)
    np.testing.assert_allclose(r / (p.w / 8.0), ph.lommel_seeliger(cosd(i), cosd(e)), rtol=1e-5)


def test_hapke_reciprocity_and_roughness_limit():
    p = ph.wac_hapke_params(band_nm=643)
    i, e = np.array([10.0, 35.0, 60.0, 75.0]), np.array([50.0, 5.0, 20.0, 40.0])
    g = np.array([45.0, 38.0, 70.0, 100.0])
    r_ie = ph.hapke(cosd(i), cosd(e), g, p)
    r_ei = ph.hapke(cosd(e), cosd(i), g, p)
    np.testing.assert_allclose(r_ie / cosd(i), r_ei / cosd(e), rtol=1e-9)   # BRDF symmetric
    smooth = ph.hapke(cosd(i), cosd(e), g, ph.HapkeParams(**{**p.__dict__, "theta_deg": 0.0}))
    tiny = ph.hapke(cosd(i), cosd(e), g, ph.HapkeParams(**{**p.__dict__, "theta_deg": 0.01}))
    np.testing.assert_allclose(tiny, smooth, rtol=1e-3)
    rough = ph.hapke(cosd(80.0), cosd(0.0), 80.0, p)
    flat = ph.hapke(cosd(80.0), cosd(0.0), 80.0, ph.HapkeParams(**{**p.__dict__,
                                                                    "theta_deg": 0.0}))
    assert rough < flat                                  # roughness darkens low-sun views


def test_hapke_radiance_factor_is_lunar():
    # WAC 604 nm at the ISIS reference geometry (60, 0, 60): I/F of a few per cent.
    r = ph.hapke(cosd(60.0), 1.0, 60.0, ph.wac_hapke_params(band_nm=604))
    assert 0.02 < r < 0.08
    assert ph.hapke(cosd(95.0), 1.0, 95.0) == 0.0


def test_normalization_factor():
    f = ph.normalization_factor(cosd(np.array([30.0, 60.0, 95.0])), 1.0,
                                np.array([30.0, 60.0, 95.0]))
    assert f[0] == pytest.approx(1.0)
    assert f[1] > 1.0 and np.isnan(f[2])


def test_wac_table_errors(tmp_path):
    with pytest.raises(InputError):
        ph.wac_hapke_params(band_nm=500)
    bad = tmp_path / "t.json"
    bad.write_text("{")
    with pytest.raises(InputError):
        ph.wac_hapke_params(path=bad)


def test_wac_table_matches_the_isis_cube(shared_data):
    import rasterio
    cube = shared_data / "images/lro_wac/1x1_70NS_7b_wbhs_albflt_grid_geirist_tcorrect.reduced.cub"
    with rasterio.open(cube) as src:
        a = src.read().astype(float)
    a[a < -1e30] = np.nan
    table = json.loads(ph.HAPKE_TABLE.read_text())["bands"]
    assert float(np.nanmedian(a[9 * 4])) == pytest.approx(table["604"]["w"], abs=1e-4)
    assert float(np.nanmedian(a[9 * 4 + 7])) == pytest.approx(table["604"]["theta_deg"], abs=1e-3)
