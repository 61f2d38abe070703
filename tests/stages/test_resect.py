"""Stage resect on a synthetic scene: fix.json fields, accuracy against the truth, no_fix."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from pipeline.geometry.selenography import xyz_to_latlon
from stages.identify import Identify
from stages.resect import Resect
from tests.stages.fixture_scene import context, make_scene


def _identify(tmp_path):
    ctx = context(tmp_path, Identify, "identify", debug_picture=False)
    Identify().run(ctx)
    shutil.copytree(ctx.out, tmp_path / "identify")


def test_fix_json_is_complete_and_accurate(tmp_path):
    sc = make_scene(tmp_path, seed=4)
    _identify(tmp_path)
    # the synthetic catalogue is exact and the detections unbiased points with 1 px noise: no
    # catalogue position error, no rim plane, no rim-ellipse offset, no common systematic
    ctx = context(tmp_path, Resect, "resect", cat_sigma_xy_rel=0.0, cat_sigma_h_rel=0.0,
                  cat_sigma_km=1e-6, cat_sigma_h_floor_km=1e-6,
                  bias_sigma_px=0.0, height_sigma_km=0.0, sigma_px=1.0,
                  sigma_rel=0.0, cat_rim_height_rel=0.0, rim_centre_correction=False)
    assert Resect().run(ctx) is None
    fix = json.loads((ctx.out / "fix.json").read_text())
    assert fix["schema"] == "selenofix.fix/1" and fix["status"] == "fixed"
    for k in ("position_km", "position_cov_km2", "cam_from_world_rotation", "latitude_deg",
              "longitude_deg", "altitude_km", "seed_xi_eta_zeta", "n_detected", "n_candidates",
              "n_inliers", "reprojection_rms_px", "crlb_position_km", "integrity"):
        assert k in fix, k
    C = np.array(fix["position_km"])
    cov = np.array(fix["position_cov_km2"])
    err = C - sc["C"]
    assert np.linalg.norm(err) < 0.3  # 1 px noise, ~40 craters, 110 km altitude
    assert err @ np.linalg.solve(cov, err) < 16.3  # chi2(3) at 99.9 %
    lat, lon, h = xyz_to_latlon(sc["C"])
    assert abs(fix["altitude_km"] - h) < 0.3
    assert abs(fix["latitude_deg"] - lat) < 0.01
    np.testing.assert_allclose(np.array(fix["seed_xi_eta_zeta"]) * 1738.1,
                               C[[1, 2, 0]], rtol=1e-9)
    assert all(c["passed"] for c in fix["integrity"].values())
    crlb = np.array(fix["crlb_position_km"])
    assert 0.5 < np.trace(cov) / np.trace(crlb) < 2.0
    # the OpenCV camera of the scene as ASP's TSAI model, at the fix
    assert fix["asp_camera"] == "camera.tsai"
    tsai = (ctx.out / "camera.tsai").read_text().splitlines()
    assert tsai[:2] == ["VERSION_4", "PINHOLE"] and "TSAI" in tsai


def test_a_camera_asp_cannot_hold_is_said_not_faked(tmp_path, monkeypatch):
    import stages.resect as resect_stage
    from pipeline.io.asp_camera import NotRepresentable

    def refuse(*a, **k):
        raise NotRepresentable("no ASP pinhole equivalent of this camera")

    monkeypatch.setattr(resect_stage, "asp_pinhole_text", refuse)
    make_scene(tmp_path, seed=4)
    _identify(tmp_path)
    ctx = context(tmp_path, Resect, "resect", cat_sigma_xy_rel=0.0, cat_sigma_h_rel=0.0,
                  cat_sigma_km=1e-6, cat_sigma_h_floor_km=1e-6, bias_sigma_px=0.0,
                  height_sigma_km=0.0, sigma_px=1.0, sigma_rel=0.0, cat_rim_height_rel=0.0,
                  rim_centre_correction=False)
    assert Resect().run(ctx) is None
    fix = json.loads((ctx.out / "fix.json").read_text())
    assert fix["status"] == "fixed" and fix["asp_camera"] is None
    assert "no ASP pinhole equivalent" in fix["asp_camera_reason"]
    assert not (ctx.out / "camera.tsai").exists()


def test_residuals_csv_and_the_systematic_nuisance_model(tmp_path):
    """The optional systematic model (a common 8 px image bias and 1 km height as nuisances,
    the magnitudes seen against the real frames' SPICE pose): the covariance covers such a
    systematic, so on this 110 km view it is larger than 2 GSD: declared as it is by default,
    refused under a 2 GSD cap (the setting for users who need one), the rejected estimate and
    the failed check with its value and limit kept; residuals.csv is written either way."""
    import csv

    make_scene(tmp_path, seed=4)
    _identify(tmp_path)
    model = dict(bias_sigma_px=8.0, height_sigma_km=1.0, sigma_px=1.0, sigma_rel=0.0,
                 cat_rim_height_rel=0.0, rim_centre_correction=False)
    ctx = context(tmp_path, Resect, "resect", **model)
    assert Resect().run(ctx) is None
    declared = json.loads((ctx.out / "fix.json").read_text())
    assert declared["status"] == "fixed" and declared["precision"]["sigma_max_gsd"] > 2.0
    shutil.rmtree(ctx.out)
    ctx = context(tmp_path, Resect, "resect", max_position_sigma_gsd=2.0, **model)
    out = Resect().run(ctx)
    fix = json.loads((ctx.out / "fix.json").read_text())
    assert out.status == "no_fix" and fix["reason"].startswith("integrity: position_sigma")
    assert fix["integrity"]["bias"]["passed"]
    assert max(fix["crlb_position_sigma_km"]) > 0.5
    # the estimate is kept, marked rejected, the same as the declared one
    rej = fix["rejected_estimate"]
    assert "not a fix" in rej["note"] and "position_km" not in fix
    assert rej["position_km"] == declared["position_km"]
    assert rej["position_cov_km2"] == declared["position_cov_km2"]
    (failed,) = fix["failed_checks"]
    assert failed["check"] == "position_sigma"
    assert failed["value"] == pytest.approx(rej["precision"]["sigma_max_km"])
    assert failed["limit"] == pytest.approx(2.0 * fix["gsd_nadir_km"])
    assert failed["limit"] < failed["value"]
    with open(ctx.out / "residuals.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == fix["n_inliers"]
    for k in ("detection", "catalogue_id", "u_px", "v_px", "du_px", "dv_px"):
        assert k in rows[0]
    d = np.array([[float(r["du_px"]), float(r["dv_px"])] for r in rows])
    # at the fix's pose the residuals carry the estimated common bias (weakly determined: it
    # trades against the position); without it they are at the 1 px noise
    np.testing.assert_allclose(d.mean(axis=0), fix["bias_px"], atol=0.5)
    r = d - np.array(fix["bias_px"])
    assert 0.5 < np.sqrt(np.mean(np.sum(r**2, axis=1))) < 2.5


def test_integrity_failure_gives_no_fix(tmp_path):
    """A prior 40 km off with a 2 km sigma: the fix disagrees with it, no position claimed."""
    make_scene(tmp_path, seed=5, position_sigma_km=2.0, prior_offset_km=[6.0, -5.0, 3.0])
    _identify(tmp_path)
    # now pretend the prior is much tighter than its real error
    doc = json.loads((tmp_path / "IMG.json").read_text())
    doc["prior"]["position_sigma_km"] = 0.5
    (tmp_path / "IMG.json").write_text(json.dumps(doc))
    ctx = context(tmp_path, Resect, "resect")
    out = Resect().run(ctx)
    fix = json.loads((ctx.out / "fix.json").read_text())
    assert out.status == "no_fix" and fix["status"] == "no_fix"
    assert "prior_position" in fix["reason"] and "position_km" not in fix
    # what was found is kept: the counts, the failed check with its value and limit, the
    # rejected estimate with its covariance
    assert fix["n_detected"] > 0 and fix["n_inliers"] >= 8 and fix["n_candidates"] > 0
    failed = {f["check"]: f for f in fix["failed_checks"]}
    assert failed["prior_position"]["value"] < failed["prior_position"]["limit"] == 1e-4
    rej = fix["rejected_estimate"]
    assert len(rej["position_km"]) == 3 and np.array(rej["position_cov_km2"]).shape == (3, 3)


def test_too_few_matches_is_no_fix(tmp_path):
    make_scene(tmp_path, seed=6)
    (tmp_path / "identify").mkdir()
    (tmp_path / "identify" / "matches.csv").write_text("detection,catalogue_id,inlier\n")
    ctx = context(tmp_path, Resect, "resect")
    out = Resect().run(ctx)
    assert out.status == "no_fix" and "matches" in out.reason
    fix = json.loads((ctx.out / "fix.json").read_text())
    assert fix["failed_checks"] == [{"check": "matches", "value": 0.0, "limit": 8.0, "text": ""}]
    assert "rejected_estimate" not in fix


def test_real_apollo_frame_end_to_end(tmp_path, repo_root):
    """AS15-M-0297 (real Apollo 15 Metric frame) through correct, detect, identify, resect.

    The matched catalogue craters sit 10-11 px from their projections with the 1971 SPICE
    pose, and so does the whole frame content against the WAC mosaic (docs/real-frames.md):
    the independent WAC-registered pose is 1.3 km and 0.6 deg from SPICE. A declared fix must
    therefore agree with the WAC reference (within 5 sigma and 10 GSD, pointing within 0.2
    deg) and lie closer to it than to SPICE.
    """
    from scipy.spatial.transform import Rotation

    from pipeline.cli.main import main as cli_main

    img = repo_root / "sample_images" / "AS15-M-0297.png"
    ref_path = repo_root / "sample_images" / "AS15-M-0297.wac_reference.json"
    spice_path = repo_root / "sample_images" / "AS15-M-0297.truth.json"
    assert img.is_file() and ref_path.is_file(), "the project ships sample_images/AS15-M-0297"
    assert cli_main(["run", str(img), "--out", str(tmp_path), "--to", "resect"]) == 0
    fix = json.loads(next((tmp_path / "AS15-M-0297").glob("04_resect/v*/fix.json")).read_text())
    res = next((tmp_path / "AS15-M-0297").glob("04_resect/v*/residuals.csv"))
    import csv

    with open(res, newline="") as fh:
        rows = list(csv.DictReader(fh))
    d = np.array([[float(r["du_px"]), float(r["dv_px"])] for r in rows])
    # each inlier within the admission test of its own noise, which grows with the crater
    nrm = np.array([float(r["normalised"]) for r in rows])
    assert np.all(nrm <= np.sqrt(13.82)) and np.all(np.array([float(r["sigma_px"])
                                                              for r in rows]) > 0)
    report = (tmp_path / "AS15-M-0297" / "report.html").read_text()
    assert "Residuals against the noise model" in report
    # identification and resection work on the real frame: many craters, most at ~1.3 px
    # (the large ones pixels off: their catalogue error is a fraction of D), all consistent
    # with the noise model
    assert fix["n_inliers"] >= 12 and len(d) == fix["n_inliers"]
    assert np.median(np.linalg.norm(d, axis=1)) < 2.5
    assert 0.3 < fix["reprojection_rms_normalised"] < 1.5
    assert fix["status"] == "fixed", fix.get("reason")
    # the fixed camera for ASP, beside fix.json in the stage and in OUT/<image_id>
    assert fix["asp_camera"] == "camera.tsai"
    tsai = (res.parent / "camera.tsai").read_text()
    assert (tmp_path / "AS15-M-0297" / "camera.tsai").read_text() == tsai
    assert '<a href="camera.tsai">' in report
    # the report's close-up draws the image orthorectified with the fix over the mosaic
    from matplotlib.figure import Figure

    from pipeline.io.imageio import read_image
    from pipeline.run.report import ortho_overlay

    ax = Figure().subplots()
    assert ortho_overlay(ax, tmp_path / "AS15-M-0297", read_image(img)[0], fix)
    (x0, x1, y0, y1) = ax.images[0].get_extent()
    lat, lon = fix["latitude_deg"], fix["longitude_deg"]
    assert x0 < lon < x1 and y0 < lat < y1  # around the sub-camera point
    assert not ortho_overlay(ax, tmp_path / "AS15-M-0297", read_image(img)[0],
                              {**fix, "status": "no_fix"})
    keys = {k.strip(): v for k, v in (x.split("=", 1) for x in tsai.splitlines() if "=" in x)}
    np.testing.assert_allclose(np.array(keys["C"].split(), float),
                               np.array(fix["position_km"]) * 1000.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.array(keys["R"].split(), float).reshape(3, 3),
                               np.array(fix["cam_from_world_rotation"]).T, atol=1e-12)
    ref = json.loads(ref_path.read_text())
    spice = json.loads(spice_path.read_text())
    C = np.array(fix["position_km"])
    e = C - ref["position_km"]
    cov = np.array(fix["position_cov_km2"])
    assert e @ np.linalg.solve(cov, e) < 25.0
    assert np.linalg.norm(e) < 10 * fix["gsd_nadir_km"]
    assert np.linalg.norm(e) < np.linalg.norm(C - spice["position_km"])
    dR = np.array(fix["cam_from_world_rotation"]) @ np.array(ref["cam_from_world_rotation"]).T
    assert np.degrees(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec())) < 0.2
