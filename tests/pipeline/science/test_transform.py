"""Tests of pipeline.science.transform and ``selenofix catalogue transform``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz
from pipeline.science.transform import (
    compare_models,
    crossmatch,
    fit_affine,
    fit_linear,
    fit_rigid,
    poly_exponents,
    poly_features,
    poly_terms,
    prior_weights,
    robust_weights,
)
from tests.conftest import REPO

UNIFIED = REPO / "data" / "catalogue" / "unified.parquet"


def _sphere_points(n, rng, lat_range=(-90, 90), lon_range=(-180, 180)):
    s = rng.uniform(np.sin(np.radians(lat_range[0])), np.sin(np.radians(lat_range[1])), n)
    lat = np.degrees(np.arcsin(s))
    lon = rng.uniform(*lon_range, n)
    return latlon_to_xyz(lat, lon)


def _tangential_noise(x, sigma, rng):
    e = rng.normal(0, 1, x.shape) * np.asarray(sigma)[..., None]
    n = x / np.linalg.norm(x, axis=1, keepdims=True)
    return e - np.sum(e * n, axis=1, keepdims=True) * n


def _synthetic_pair(rng, n=800, rotvec_deg=(0.01, -0.02, 0.015), t=(0.5, -0.3, 0.2),
                    sigma=0.3):
    """Source on the sphere; reference = rotated + offset, projected back on the sphere."""
    y = _sphere_points(n, rng)
    r = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    x = y @ r.T + np.asarray(t)
    x = x / np.linalg.norm(x, axis=1, keepdims=True) * R_MOON_KM
    x = x + _tangential_noise(x, np.full(n, sigma), rng)
    truth = np.concatenate([Rotation.from_matrix(r).as_rotvec(), t])
    return y, x, truth


# --------------------------------------------------------------------------- terms


def test_poly_terms_count_and_names():
    assert len(poly_exponents(2)) == 10 and len(poly_exponents(3)) == 20
    names = poly_terms(3)
    assert names[:4] == ["1", "x", "y", "z"] and "xyz" in names and "x3" in names
    u = np.array([[2.0, 3.0, 5.0]])
    phi = poly_features(u, degree=3)
    assert phi[0, names.index("xyz")] == 30.0
    assert phi[0, names.index("y2")] == 9.0
    with pytest.raises(ValueError):
        poly_features(np.zeros((3, 2)), degree=2)


# --------------------------------------------------------------------------- rigid


def test_rigid_recovers_rotation_offset_within_sigmas():
    rng = np.random.default_rng(11)
    y, x, truth = _synthetic_pair(rng)
    fit = fit_rigid(y, x, tangential=True)
    z = (fit.params - truth) / fit.sigmas
    assert np.all(np.abs(z) < 3.5), z
    assert fit.s0 == pytest.approx(0.3, rel=0.1)
    assert np.allclose(fit.rotation.T @ fit.rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)


def test_rigid_sigmas_are_calibrated_monte_carlo():
    rng = np.random.default_rng(12)
    zs = []
    for _ in range(30):
        y, x, truth = _synthetic_pair(rng, n=300)
        fit = fit_rigid(y, x, tangential=True, robust="none")
        zs.append((fit.params - truth) / fit.sigmas)
    zs = np.array(zs)
    # standardised errors have unit spread (30 x 6 values: 0.8..1.2 is > 3 sigma wide)
    assert 0.8 < np.std(zs) < 1.2
    assert abs(np.mean(zs)) < 0.3


def test_isotropic_fit_of_sphere_positions_is_biased():
    """Why positions on the sphere need tangential weights: the radial part biases t."""
    rng = np.random.default_rng(13)
    y, x, truth = _synthetic_pair(rng)
    iso = fit_rigid(y, x, tangential=False, robust="none")
    tan = fit_rigid(y, x, tangential=True, robust="none")
    assert np.max(np.abs(iso.params[3:] - truth[3:]) / iso.sigmas[3:]) > 5
    assert np.max(np.abs(tan.params[3:] - truth[3:]) / tan.sigmas[3:]) < 3.5


def test_similarity_in_3d_recovers_scale():
    rng = np.random.default_rng(14)
    y = _sphere_points(500, rng) * rng.uniform(0.99, 1.01, (500, 1))
    r = Rotation.from_rotvec([1e-4, 2e-4, -3e-4]).as_matrix()
    x = 1.0002 * y @ r.T + np.array([0.2, 0.1, -0.4]) + rng.normal(0, 0.2, (500, 3))
    fit = fit_rigid(y, x, scale=True)
    truth = np.concatenate([[1e-4, 2e-4, -3e-4], [0.2, 0.1, -0.4], [2e-4]])
    assert np.all(np.abs((fit.params - truth) / fit.sigmas) < 3.5)
    with pytest.raises(ValueError):
        fit_rigid(y, x, scale=True, tangential=True)


def test_robust_reweighting_resists_mismatches():
    rng = np.random.default_rng(15)
    y, x, truth = _synthetic_pair(rng, n=600)
    bad = rng.choice(600, 40, replace=False)
    x = x.copy()
    x[bad] += _tangential_noise(x[bad], np.full(40, 15.0), rng)
    plain = fit_rigid(y, x, tangential=True, robust="none")
    for kind in ("huber", "tukey"):
        fit = fit_rigid(y, x, tangential=True, robust=kind)
        assert np.all(np.abs((fit.params - truth) / fit.sigmas) < 4), kind
        assert np.median(fit.weights[bad]) < 0.3
    assert np.linalg.norm(plain.params[3:] - truth[3:]) > \
        2 * np.linalg.norm(fit.params[3:] - truth[3:])
    with pytest.raises(ValueError):
        robust_weights(np.zeros((3, 3)), np.ones(3), kind="cauchy")


# --------------------------------------------------------------------------- affine, poly


def test_affine_recovers_general_matrix():
    rng = np.random.default_rng(16)
    y = _sphere_points(600, rng) * rng.uniform(0.995, 1.005, (600, 1))
    a = np.eye(3) + rng.normal(0, 2e-4, (3, 3))
    x0 = np.array([0.3, -0.2, 0.1])
    x = y @ a.T + x0 + rng.normal(0, 0.2, (600, 3))
    fit = fit_affine(y, x, robust="none")
    a_hat, x0_hat, sa, sx0 = fit.affine()
    assert np.all(np.abs((a_hat - a) / sa) < 4)
    assert np.all(np.abs((x0_hat - x0) / sx0) < 4)
    # the tangential variant cannot see an isotropic scale and leaves it out
    tan = fit_affine(y, x, robust="none", tangential=True)
    assert np.isfinite(tan.s0).all()


def test_floating_polynomial_finds_a_real_distortion():
    rng = np.random.default_rng(17)
    y = _sphere_points(1500, rng)
    u = y / R_MOON_KM
    x = y.copy()
    x[:, 0] += 1.5 * u[:, 0] * u[:, 1] + 1.0 * u[:, 2] ** 3  # km: a systematic distortion
    x = x / np.linalg.norm(x, axis=1, keepdims=True) * R_MOON_KM
    x += _tangential_noise(x, np.full(1500, 0.2), rng)
    res = {m.name: m for m in compare_models(y, x, criterion="bic")}
    poly3 = res["poly3"]
    assert "xy" in poly3.terms[0] and "z3" in poly3.terms[0]
    gain = 1 - poly3.cv_rms_km / res["rigid"].cv_rms_km
    assert gain > 0.2
    assert res["poly3"].cv_rms_km < res["poly2"].cv_rms_km
    # and on a purely rigid truth the gain is nil
    y2, x2, _ = _synthetic_pair(rng, n=1500)
    res2 = {m.name: m for m in compare_models(y2, x2, degrees=(2,))}
    assert abs(1 - res2["poly2"].cv_rms_km / res2["rigid"].cv_rms_km) < 0.02


def test_fit_linear_apply_roundtrip():
    rng = np.random.default_rng(18)
    y = _sphere_points(300, rng)
    x = y + np.array([0.1, 0.2, 0.3]) + rng.normal(0, 0.01, (300, 3))
    fit = fit_linear(y, x, degree=1, subsets=[[0]] * 3, robust="none")
    np.testing.assert_allclose([c[0] for c in fit.coef], [0.1, 0.2, 0.3], atol=3e-3)
    assert np.sqrt(np.mean((fit.apply(y) - x) ** 2)) < 0.02


# --------------------------------------------------------------------------- matching


def test_crossmatch_mutual_nearest():
    rng = np.random.default_rng(20)
    y = _sphere_points(500, rng)
    d = rng.uniform(10, 50, 500)
    x = y + _tangential_noise(y, 0.03 * d, rng)
    perm = rng.permutation(500)
    i_src, i_ref = crossmatch(y, d, x[perm], d[perm] * 1.05)
    assert len(i_src) > 480
    assert np.all(perm[i_ref] == i_src)
    # incompatible diameters never match
    i2, _ = crossmatch(y, d, x, d * 3)
    assert len(i2) == 0
    w = prior_weights(d, d)
    assert w.mean() == pytest.approx(1.0) and w[np.argmin(d)] == w.max()


# --------------------------------------------------------------------------- real data, CLI


def test_real_catalogue_pair_lroc_iau(tmp_path):
    from pipeline.cli.main import main

    out = tmp_path / "lroc_in_iau.csv"
    rep = tmp_path / "report.json"
    rc = main(["catalogue", "transform", "lroc", "--to", "iau2015", "--degrees", "2",
               "--out", str(out), "--report", str(rep), "--model", "rigid"])
    assert rc == 0
    r = json.loads(rep.read_text())
    assert r["n_matched"] > 2000 and r["frame"] == "MOON_ME"
    m = {x["name"]: x for x in r["models"]}
    rigid = m["rigid"]
    # measured: the two systems agree to a few arcsec and tens of metres
    for k in ("rot_x_arcsec", "rot_y_arcsec", "rot_z_arcsec"):
        assert abs(rigid["params"][k][0]) < 30
    assert rigid["rms_km"] < 1.0
    # the seed's "> 10 %" gain of the floating model is not seen on this pair
    assert -1 < m["poly2"]["cv_improvement_vs_rigid_pct"] < 10
    lines = out.read_text().splitlines()
    assert lines[0].startswith("source,source_id,lat_deg,lon_deg")
    assert len(lines) - 1 > 15000
    shifts = np.array([float(s.split(",")[7]) for s in lines[1:]])
    assert np.median(shifts) < 0.5


def test_cli_input_errors(tmp_path):
    from pipeline.cli.main import main

    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["catalogue", "transform", str(bad), "--to", str(bad)]) == 2
    if UNIFIED.is_file():
        assert main(["catalogue", "transform", "nosuchsource", "--to", "lroc"]) == 2
        assert main(["catalogue", "transform", "lroc", "--to", "iau2015",
                     "--degrees", "5"]) == 2
        for bad_option in (["--folds", "1"], ["--folds", "1000000"], ["--max-sep", "-1"],
                           ["--min-pairs", "0"]):
            assert main(["catalogue", "transform", "lroc", "--to", "iau2015",
                         *bad_option]) == 2, bad_option


def test_cli_csv_sources(tmp_path):
    """Two CSV files (no unified catalogue): nearest-neighbour matching, fit, output."""
    from pipeline.cli.main import main

    rng = np.random.default_rng(21)
    n = 400
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
    lon = rng.uniform(-180, 180, n)
    d = rng.uniform(20, 80, n)
    y = latlon_to_xyz(lat, lon)
    r = Rotation.from_rotvec(np.radians([0.0, 0.0, 0.01])).as_matrix()
    x = y @ r.T
    x += _tangential_noise(x, 0.01 * d, rng)
    from pipeline.geometry.selenography import xyz_to_latlon

    lat2, lon2, _ = xyz_to_latlon(x)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("Lat,Lon,Diam_km\n" + "".join(f"{p},{q},{s}\n" for p, q, s in
                                                zip(lat, lon, d, strict=True)))
    b.write_text("lat_deg,lon_deg,diameter_km\n" + "".join(
        f"{p},{q},{s}\n" for p, q, s in zip(lat2, lon2, d, strict=True)))
    rep = tmp_path / "r.json"
    assert main(["catalogue", "transform", str(a), "--to", str(b), "--degrees", "2",
                 "--report", str(rep), "--out", str(tmp_path / "o.csv")]) == 0
    rigid = json.loads(rep.read_text())["models"][0]
    rz, srz = rigid["params"]["rot_z_arcsec"]
    assert abs(rz - 36.0) < 4 * srz
