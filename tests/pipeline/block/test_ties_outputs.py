"""pipeline.block.ties (image matching with a known shift) and pipeline.block.outputs /
report (the files of a block, on a synthetic strip)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter, map_coordinates

from pipeline.block.adjust import TieSet
from pipeline.block.assemble import BlockOutcome
from pipeline.block.frames import FrameRecord, catalogue_model, estimate_of, time_seconds
from pipeline.block.outputs import write_block
from pipeline.block.solve import solve_block
from pipeline.block.synthetic import synthetic_strip
from pipeline.block.ties import TieOptions, match_pair, tie_set
from pipeline.geometry.camera import FrameCamera, Pose, project_world
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz
from pipeline.io.stagefiles import FIX_SCHEMA


def _texture(seed, shape=(400, 400)):
    rng = np.random.default_rng(seed)
    return sum(gaussian_filter(rng.normal(size=shape), s) * s for s in (1.5, 3.0, 6.0))


def test_matching_recovers_a_known_shift():
    """Image b is image a moved by (+12.3, -4.7) px: every tie says so to 0.05 px (median)."""
    a = _texture(1)
    yy, xx = np.mgrid[0:400, 0:400].astype(float)
    b = map_coordinates(a, [yy + 4.7, xx - 12.3], order=3, mode="reflect")
    mask = np.ones(a.shape, bool)
    pm = match_pair(a, b, mask, mask, options=TieOptions(grid=8, min_inliers=10))
    assert len(pm.uv_a) >= 30 and pm.n_ransac >= len(pm.uv_a)
    d = pm.uv_b - pm.uv_a
    np.testing.assert_allclose(np.median(d, axis=0), [12.3, -4.7], atol=0.05)
    # nothing to match in a blank image
    blank = match_pair(a, np.zeros_like(a), mask, mask)
    assert len(blank.uv_a) == 0


class _Flat:
    """A DEM of height 0 everywhere (the sphere)."""

    height_range_km = (0.0, 0.0)
    pixel_size_km = 1.0

    def height_km(self, lat, lon):
        return np.zeros(np.shape(lat))


def test_tie_set_starts_on_the_dem_and_gates_a_wrong_match():
    cam = FrameCamera(500, 500, 400.0, 400.0, 250.0, 250.0)
    G = latlon_to_xyz(np.array([0.0]), np.array([0.0]), np.array([0.0]))[0]
    up = G / np.linalg.norm(G)
    R = np.array([[0, 1.0, 0], [0, 0, -1.0], [-1.0, 0, 0]])  # nadir at lat 0, lon 0
    poses = [(R, G + 100 * up), (R, G + 100 * up + np.array([0, 20.0, 0]))]
    rng = np.random.default_rng(3)
    lat, lon = rng.uniform(-1, 1, 30), rng.uniform(-0.3, 1.0, 30)
    P = latlon_to_xyz(lat, lon, np.zeros(30))
    ua, _ = project_world(cam, Pose.from_center(*poses[0]), P)
    ub, _ = project_world(cam, Pose.from_center(*poses[1]), P)
    ok = np.all((ua > 0) & (ua < 500) & (ub > 0) & (ub < 500), axis=1)
    ua, ub = ua[ok], ub[ok]
    ub[0] += 40.0  # a wrong match
    ties, summary = tie_set([(0, 1, ua, ub)], [cam, cam], poses, _Flat())
    assert summary[0]["n_matched"] == len(ua) and summary[0]["n_kept"] == len(ua) - 1
    np.testing.assert_allclose(np.linalg.norm(ties.X0, axis=1), R_MOON_KM, atol=1e-6)
    np.testing.assert_allclose(ties.X0, P[ok][1:], atol=1e-6)
    assert list(np.bincount(ties.point)) == [2] * (len(ua) - 1)


def test_catalogue_model_and_times():
    X = latlon_to_xyz(np.array([0.0]), np.array([0.0]), np.array([0.0]))
    cfg = {"cat_rim_height_rel": 0.03, "cat_rim_height_max_km": 1.5, "cat_sigma_km": 0.05,
           "cat_sigma_xy_rel": 0.03, "cat_sigma_h_floor_km": 0.2, "cat_sigma_h_rel": 0.035,
           "cat_sigma_h_max_km": 1.1}
    Xr, sxy, sh = catalogue_model(X, np.array([10.0]), cfg)
    np.testing.assert_allclose(np.linalg.norm(Xr), R_MOON_KM + 0.3)
    np.testing.assert_allclose(sxy, np.hypot(0.05, 0.3))
    np.testing.assert_allclose(sh, np.hypot(0.2, 0.35))
    with pytest.raises(ValueError, match="catalogue model"):
        catalogue_model(X, np.array([10.0]), {})
    assert time_seconds("2000-01-01T00:00:25.5Z") == pytest.approx(25.5)
    assert (time_seconds("1971-07-31T01:25:27.443Z")
            - time_seconds("1971-07-31T01:25:02.243Z")) == pytest.approx(25.2)


def _outcome(strip, names):
    recs = []
    for i, f in enumerate(strip.frames):
        recs.append(FrameRecord(
            image_id=names[i], fix={"status": "fixed", "n_candidates": len(f.uv),
                                    "stages": {"resect": "v7-x"}, "gsd_nadir_km": 0.164},
            estimate="fixed", why_not="", camera=f.camera, time_s=float(f.time_s), R0=f.R0,
            C0=f.C0, P0=strip.single_cov[i], uv=f.uv, sigma_px=f.sigma_px,
            ids=np.array([f"c{c}" for c in f.crater], dtype=object), cat_config={},
            serial=f"SERIAL/{i}", stamp="2026-01-01T00:00:00", n_detected=3 * len(f.uv)))
    res = solve_block(strip.frames, strip.craters, P_single=strip.single_cov,
                      ties=strip.ties)
    ids = np.array([f"c{c}" for c in range(len(strip.craters.X))], dtype=object)
    return BlockOutcome(recs, list(range(len(recs))), [], res, strip.craters, ids,
                        [f.crater for f in strip.frames], [])


def test_block_files(tmp_path):
    """Each frame's joint fix (schema, source, covariance), the foreign one no_fix with its
    reason; the control network holds craters and tie points; the report escapes names."""
    s = synthetic_strip(31, n_frames=4, foreign=3, n_ties=150)
    names = ["F0", "F1", 'F2<script>"&', "F3"]
    out = _outcome(s, names)
    doc = write_block(tmp_path, out)
    assert doc["n_fixed"] == 3 and doc["n_frames"] == 4
    for i, name in enumerate(names):
        fix = json.loads((tmp_path / f"{name}.fix.json").read_text())
        assert fix["schema"] == FIX_SCHEMA and fix["source"] == "block"
        assert fix["image_id"] == name
        if i == 3:
            assert fix["status"] == "no_fix" and "orbit" in fix["reason"]
            assert "position_km" not in fix
            continue
        assert fix["status"] == "fixed"
        P = np.array(fix["position_cov_km2"])
        assert P.shape == (3, 3) and np.all(np.linalg.eigvalsh(P) > 0)
        e = np.array(fix["position_km"]) - s.C_true[i]
        assert np.sqrt(e @ np.linalg.solve(P, e)) < 5
        assert set(fix["position_sigma_orbit_km"]) == {"along", "cross", "radial"}
        assert fix["n_ties"] > 10 and fix["latitude_deg"] < 0
    cnet = (tmp_path / "block_cnet.pvl").read_text()
    n_points = cnet.count("Object = ControlPoint")
    assert n_points == doc["control_network"]["points"]
    assert 'PointId                 = "tie_' in cnet and 'PointId                 = "c' in cnet
    assert "SERIAL/3" not in cnet  # the isolated frame's measures are left out
    html = (tmp_path / "report.html").read_text()
    assert "<script>" not in html and "F2&lt;script&gt;&quot;&amp;" in html
    assert "F2%3Cscript%3E%22%26.fix.json" in html
    assert "<svg" in html and "<polygon" in html


def test_tie_set_type():
    t = TieSet(np.zeros((1, 3)), np.array([0, 1]), np.array([0, 0]), np.zeros((2, 2)),
               np.ones(2))
    assert len(t) == 1


def test_which_estimate_a_fix_gives():
    est = {"position_km": [1, 2, 3], "cam_from_world_rotation": np.eye(3).tolist()}
    assert estimate_of({"status": "fixed", **est})[0] == "fixed"
    kind, rej, _ = estimate_of({"status": "no_fix", "reason": "integrity: x",
                                "rejected_estimate": {"note": "not a fix", **est}})
    assert kind == "rejected" and rej["position_km"] == [1, 2, 3]
    kind, rej, why = estimate_of({"status": "no_fix", "reason": "identify: 3 inliers"})
    assert kind == "none" and rej is None and why == "no_fix: identify: 3 inliers"
