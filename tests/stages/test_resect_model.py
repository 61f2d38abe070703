"""Stage resect with detections that are rim-ellipse centres (the detect stage's output) and
one gross outlier: the rim-centre correction and the data snooping, known answers."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from pipeline.resect.resection import project_points, rim_centre_offset_px
from stages.identify import Identify
from stages.resect import Resect
from tests.stages.fixture_scene import context, make_scene

EXACT = {"cat_sigma_xy_rel": 0.0, "cat_sigma_h_rel": 0.0, "cat_sigma_km": 1e-6,
         "cat_sigma_h_floor_km": 1e-6,
         "bias_sigma_px": 0.0, "height_sigma_km": 0.0, "sigma_px": 0.3, "sigma_rel": 0.0,
         "cat_rim_height_rel": 0.0}


def _rewrite_as_ellipse_centres(root, sc, *, noise_px=0.3, outlier_px=None, seed=0):
    """craters.csv: each catalogue detection moved to the centre of its projected rim ellipse
    (plus ``noise_px`` Gaussian noise); optionally one detection moved by ``outlier_px``."""
    rng = np.random.default_rng(seed)
    path = root / "detect" / "craters.csv"
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    cat = sc["cat"]
    R, t = sc["pose"].R, sc["pose"].t
    from pipeline.geometry.camera import FrameCamera

    K = FrameCamera(width=1012, height=1012, fx=672.2, fy=672.2, cx=506, cy=506).K
    idx = np.flatnonzero(sc["truth"] >= 0)
    X = cat.xyz_km[sc["truth"][idx]]
    D = np.asarray(cat.column("diameter_km"), float)[sc["truth"][idx]]
    uv = project_points(K, R, t, X)[0] + rim_centre_offset_px(X, D, K, R, t)
    uv += rng.normal(0, noise_px, uv.shape)
    if outlier_px is not None:
        uv[0] += [outlier_px, 0.0]
    for k, i in enumerate(idx):
        rows[i]["u_px"], rows[i]["v_px"] = f"{uv[k, 0]:.4f}", f"{uv[k, 1]:.4f}"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return float(np.max(np.linalg.norm(rim_centre_offset_px(X, D, K, R, t), axis=1)))


def _run(tmp_path, sc, name, **cfg):
    """Resect with a config (keys the section does not have yet set on the instance)."""
    import dataclasses

    known = {f.name for f in dataclasses.fields(Resect.Config)}
    ctx = context(tmp_path, Resect, name, **{k: v for k, v in cfg.items() if k in known})
    for k, v in cfg.items():
        if k not in known:
            object.__setattr__(ctx.config, k, v)
    Resect().run(ctx)
    fix = json.loads((ctx.out / "fix.json").read_text())
    shutil.rmtree(ctx.out)
    return fix


def _identify(tmp_path):
    ctx = context(tmp_path, Identify, "identify", debug_picture=False)
    Identify().run(ctx)
    shutil.copytree(ctx.out, tmp_path / "identify")


def _oblique(monkeypatch):
    """The fixture scene seen 25 deg off nadir (the rendered suites go to 30 deg)."""
    from pipeline.evaluate.synthetic_views import view_pose
    from tests.stages import fixture_scene

    monkeypatch.setattr(fixture_scene, "view_pose", lambda *a, **k: view_pose(
        *a, **{**k, "tilt_deg": (25.0, -8.0)}))


def test_rim_centre_correction_removes_the_perspective_bias(tmp_path, monkeypatch):
    """Detections at the rim-ellipse centres (0.3 px noise), 25 deg off nadir: the stage,
    which corrects for the offset, fixes within its covariance; with the correction off the
    same data give a pose outside its 95 % ellipsoid and several times farther (in its sigmas),
    or lose the large craters."""
    _oblique(monkeypatch)
    sc = make_scene(tmp_path, seed=4, k1=0.0)
    max_off = _rewrite_as_ellipse_centres(tmp_path, sc)
    assert max_off > 1.5  # the scene has craters whose ellipse centre is pixels away
    _identify(tmp_path)
    on = _run(tmp_path, sc, "on", **EXACT)
    # (the correction alone: no snooping, no re-association, which would take back at the
    # biased pose some of the large craters that the uncorrected RANSAC leaves out)
    off = _run(tmp_path, sc, "off", **EXACT, rim_centre_correction=False, snoop_alpha=0.0,
               reassociate=False)
    assert on["status"] == "fixed" and on["rim_centre_correction"]
    e = np.array(on["position_km"]) - sc["C"]
    m2_on = e @ np.linalg.solve(np.array(on["position_cov_km2"]), e)
    assert m2_on < 16.3
    assert on["rim_centre_offset_max_px"] > 1.5
    if off["status"] == "fixed":
        e2 = np.array(off["position_km"]) - sc["C"]
        m2 = e2 @ np.linalg.solve(np.array(off["position_cov_km2"]), e2)
        assert (m2 > 7.81 and m2 > 4 * m2_on) or off["n_inliers"] < on["n_inliers"]
        assert off["reprojection_rms_normalised"] > on["reprojection_rms_normalised"]
    else:  # the uncorrected offsets are seen as residuals far beyond the 0.3 px noise
        assert "residuals_chi2" in off["reason"], off["reason"]


def test_data_snooping_drops_a_gross_inlier(tmp_path):
    """One detection 3.5 px off (inside RANSAC's 4 px, 12 sigma of a 0.3 px noise): snooping
    removes it and the fix passes; without snooping the chi2 check refuses the image."""
    sc = make_scene(tmp_path, seed=4, k1=0.0)
    _rewrite_as_ellipse_centres(tmp_path, sc, outlier_px=3.5)
    _identify(tmp_path)
    on = _run(tmp_path, sc, "snoop", **EXACT)
    off = _run(tmp_path, sc, "nosnoop", **EXACT, snoop_alpha=0.0)
    assert on["n_snooped"] >= 1 and on["status"] == "fixed"
    assert off["n_snooped"] == 0
    assert off["status"] == "no_fix" and "residuals_chi2" in off["reason"]


def test_readmission_takes_back_the_large_craters(tmp_path):
    """The large craters' detections moved by 0.1 D (catalogue-like errors of 2 sigma under a
    0.05 D model, 5-10 px: beyond RANSAC's 4 px): re-admission by the noise model's chi2
    test gives them back to the fix, which stays within its covariance; without it they stay
    out. (The position-sigma cap is lifted: under this coarse model the sigma is above it.)"""
    sc = make_scene(tmp_path, seed=4, k1=0.0)
    _rewrite_as_ellipse_centres(tmp_path, sc)
    path = tmp_path / "detect" / "craters.csv"
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    rng = np.random.default_rng(1)
    moved = 0
    for i in np.flatnonzero(sc["truth"] >= 0):
        D = float(rows[i]["diameter_px"])
        if 0.1 * D > 5.0:
            a = rng.uniform(0, 2 * np.pi)
            rows[i]["u_px"] = f"{float(rows[i]['u_px']) + 0.1 * D * np.cos(a):.4f}"
            rows[i]["v_px"] = f"{float(rows[i]['v_px']) + 0.1 * D * np.sin(a):.4f}"
            moved += 1
    assert moved >= 4
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    _identify(tmp_path)
    model = {**EXACT, "cat_sigma_xy_rel": 0.05, "max_position_sigma_gsd": 1000.0}
    on = _run(tmp_path, sc, "readmit", **model)
    off = _run(tmp_path, sc, "noreadmit", **model, readmit_alpha=0.0)
    assert on["status"] == "fixed", on.get("reason")
    assert on["n_readmitted"] >= moved - 1 and off["n_readmitted"] == 0
    assert on["n_inliers"] >= off["n_inliers"] + moved - 1
    e = np.array(on["position_km"]) - sc["C"]
    assert e @ np.linalg.solve(np.array(on["position_cov_km2"]), e) < 16.3


def test_detection_noise_grows_near_the_border():
    """The border term of the detection noise model, known values: 1 away from the border
    (3 radii and more), 1 + 0.17 x 1.5^2 at 1.5 radii, 1 + 0.17 x 3^2 on it; off by default."""
    from pipeline.resect.noise import sigma_model

    d = np.full(4, 20.0)                                 # 10 px radius
    uv = np.array([[500.0, 500.0], [30.0, 500.0], [500.0, 1000.0 - 15.0], [0.0, 0.0]])
    base = np.hypot(0.55, 0.011 * 20.0)
    s = sigma_model(d, sigma_px=0.55, sigma_rel=0.011, uv_px=uv, width=1000, height=1000,
                    border_rel=0.17, border_radii=3.0)
    np.testing.assert_allclose(s / base, [1.0, 1.0, 1 + 0.17 * 1.5**2, 1 + 0.17 * 9], rtol=1e-12)
    np.testing.assert_allclose(sigma_model(d, sigma_px=0.55, sigma_rel=0.011), base)
    with pytest.raises(ValueError, match="uv_px"):
        sigma_model(d, sigma_px=0.55, sigma_rel=0.011, uv_px=uv[:2], width=1000, height=1000,
                    border_rel=0.17, border_radii=3.0)


def test_reassociation_takes_back_what_identify_left_out(tmp_path):
    """Six true matches removed from identify's matches.csv (as a worse prior can leave them
    out): at the refined pose resect pairs those detections with their catalogue craters again
    and admits them by the chi2 test, so the fix has the full set; with ``reassociate`` off it
    has six fewer. Both stay within their covariance."""
    sc = make_scene(tmp_path, seed=4, k1=0.0)
    _rewrite_as_ellipse_centres(tmp_path, sc)
    _identify(tmp_path)
    path = tmp_path / "identify" / "matches.csv"
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    full = _run(tmp_path, sc, "full", **EXACT)
    kept = [r for r in rows if r["inlier"] != "1"] + [r for r in rows if r["inlier"] == "1"][6:]
    assert len(kept) == len(rows) - 6
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(kept)
    on = _run(tmp_path, sc, "reassociate", **EXACT)
    off = _run(tmp_path, sc, "noreassociate", **EXACT, reassociate=False)
    assert full["status"] == on["status"] == off["status"] == "fixed"
    assert full["n_reassociated"] == 0
    assert on["n_reassociated"] >= 6
    assert on["n_inliers"] == full["n_inliers"]
    assert off["n_inliers"] == full["n_inliers"] - 6 and off["n_reassociated"] == 0
    for fix in (on, off):
        e = np.array(fix["position_km"]) - sc["C"]
        assert e @ np.linalg.solve(np.array(fix["position_cov_km2"]), e) < 16.3
    np.testing.assert_allclose(on["position_km"], full["position_km"], atol=1e-6)
