"""Tests of pipeline.detect.crater_detection: synthetic scenes with known craters, a real frame."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.detect.crater_detection import (
    crater_template,
    detect_craters,
    match_craters,
    nadir_homography,
    sun_direction_in_image,
    warp_homography,
)
from pipeline.evaluate.crater_scene import crater_scene, random_craters
from pipeline.evaluate.detect_eval import score, sun_frame_offsets

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(11)
    shape = (640, 640)
    craters = random_craters(shape, 70, min_diameter_px=8, max_diameter_px=160, rng=rng)
    img = crater_scene(shape, craters, sun_azimuth_deg=140.0, sun_elevation_deg=25.0,
                       roughness=0.4, noise=0.02, albedo_variation=0.05, seed=3)
    return img, craters


def test_known_craters_are_found_precisely(scene):
    img, cr = scene
    det = detect_craters(img, sun_azimuth_deg=140.0, sun_elevation_deg=25.0, gsd_km=0.1)
    s = score(np.c_[det.u_px, det.v_px], det.diameter_px, cr[:, :2], cr[:, 2])
    # the targets for craters >= 10 px
    assert s["recall"] >= 0.9
    assert s["precision"] >= 0.9
    assert s["centre_err_px_median"] <= 0.5
    assert s["diameter_err_pct_median"] <= 5.0
    assert np.allclose(det.diameter_km, det.diameter_px * 0.1)
    assert np.all((det.confidence > 0) & (det.confidence <= 1))
    assert np.all(det.b_px <= det.a_px + 1e-9)


def test_the_sun_model_matters(scene):
    """With the Sun on the wrong side the crescents do not fit: far fewer craters."""
    img, cr = scene
    right = detect_craters(img, sun_azimuth_deg=140.0, sun_elevation_deg=25.0)
    wrong = detect_craters(img, sun_azimuth_deg=320.0, sun_elevation_deg=25.0)
    s_r = score(np.c_[right.u_px, right.v_px], right.diameter_px, cr[:, :2], cr[:, 2])
    s_w = score(np.c_[wrong.u_px, wrong.v_px], wrong.diameter_px, cr[:, :2], cr[:, 2])
    assert s_w["recall"] < 0.5 * s_r["recall"]


@pytest.mark.parametrize(("diameter_px", "depth_ratio", "sun_az"),
                         [(380.0, 0.18, 30.0), (380.0, 0.08, 200.0), (300.0, 0.08, 30.0)])
def test_a_crater_of_three_quarters_of_the_frame(diameter_px, depth_ratio, sun_az):
    """The issue's range "to a large fraction of the image": one crater of 0.6-0.75 of a
    512 px frame, fresh or degraded, on a rough plain under a 20 deg Sun (the default
    largest diameter is 0.8 of the smaller side)."""
    cr = np.array([[262.0, 251.0, diameter_px]])
    img = crater_scene((512, 512), cr, sun_azimuth_deg=sun_az, sun_elevation_deg=20.0,
                       roughness=1.0, noise=0.02, seed=1, depth_ratio=depth_ratio)
    det = detect_craters(img, sun_azimuth_deg=sun_az, sun_elevation_deg=20.0)
    j = int(np.argmax(det.diameter_px))
    assert det.confidence[j] >= 0.9
    assert math.hypot(det.u_px[j] - 262.0, det.v_px[j] - 251.0) <= 0.01 * diameter_px
    assert abs(det.diameter_px[j] / diameter_px - 1.0) <= 0.02


def test_a_megapixel_scene():
    """A 1 Mpx scene of 60 craters (the speed target, < 1 s on one core, is measured by
    bench/bench_detect.py, s/Mpx, not asserted by a timed test)."""
    rng = np.random.default_rng(2)
    cr = random_craters((1000, 1000), 60, min_diameter_px=8, max_diameter_px=150, rng=rng)
    img = crater_scene((1000, 1000), cr, sun_azimuth_deg=30.0, sun_elevation_deg=30.0,
                       noise=0.02, seed=1)
    det = detect_craters(img, sun_azimuth_deg=30.0, sun_elevation_deg=30.0)
    assert len(det) > 40


@pytest.mark.parametrize("kind", ["blank", "saturated", "nan", "tiny", "flat"])
def test_bad_input_gives_an_empty_list_with_a_warning(kind):
    rng = np.random.default_rng(0)
    img = {"blank": np.full((200, 200), 7.0),
           "saturated": np.where(rng.uniform(size=(200, 200)) < 0.8, 255.0, 100.0),
           "nan": np.full((200, 200), np.nan),
           "tiny": rng.normal(size=(10, 10)),
           "flat": 100 + rng.normal(0, 1, (300, 300))}[kind]
    det = detect_craters(img, sun_azimuth_deg=0.0, sun_elevation_deg=20.0)
    assert len(det) == 0
    assert det.warnings and isinstance(det.warnings[0], str)


def test_shape_checks():
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        detect_craters(np.zeros((3, 4, 5)), sun_azimuth_deg=0.0)
    with pytest.raises(ValueError, match="mask"):
        detect_craters(np.zeros((64, 64)), sun_azimuth_deg=0.0, mask=np.ones((8, 8), bool))
    with pytest.raises(ValueError, match="positive"):
        crater_template(0.0, sun_azimuth_deg=0, sun_elevation_deg=20)


def test_template_is_dark_on_the_sun_side():
    t = crater_template(6.0, sun_azimuth_deg=0.0, sun_elevation_deg=20.0)  # Sun towards +u
    k = t.shape[0] // 2
    inner = 3
    assert t[k, k + inner] < 0.2 * t[k, k - inner]  # shadow near the Sun-side wall
    assert t.shape[0] % 2 == 1


def test_sun_direction_in_image_simple_projection():
    # orthographic "camera": u = y_world, v = -z_world (looking down -x onto x = R)
    def project(X):
        X = np.asarray(X)
        return np.c_[X[:, 1], -X[:, 2]]

    g = np.array([1737.4, 0.0, 0.0])
    sun = np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0])
    az, el = sun_direction_in_image(project, g, sun)
    assert abs(az - 0.0) < 1e-6 and abs(el - 60.0) < 1e-6


def test_nadir_homography_makes_a_tilted_view_fronto_parallel():
    R0 = np.array([[0, 1.0, 0], [0, 0, -1.0], [-1.0, 0, 0]])  # looking down -x
    t = math.radians(25)
    tilt = np.array([[1, 0, 0], [0, math.cos(t), -math.sin(t)], [0, math.sin(t), math.cos(t)]])
    R = tilt @ R0
    C = np.array([1737.4 + 100.0, 0, 0])
    K = np.array([[500.0, 0, 256], [0, 500.0, 256], [0, 0, 1]])
    d = R.T @ np.array([0, 0, 1.0])
    tt = -(C[0] - 1737.4) / d[0]
    G = C + tt * d
    G = G / np.linalg.norm(G) * 1737.4
    H, shape, Kv, Rv, tilt_deg = nadir_homography(K, R, C, G, shape=(512, 512), gsd_km=0.2)
    # 25 deg off nadir, plus the curvature between the nadir and the ground point seen
    expect = math.degrees(math.acos(float(-(G / np.linalg.norm(G)) @ R[2])))
    assert 25.0 < tilt_deg and abs(tilt_deg - expect) < 1e-6
    # a small ground circle around G projects to a near circle in the virtual view
    n = G / np.linalg.norm(G)
    e1 = np.cross(n, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    ph = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    X = G + 5.0 * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2)
    Xc = (X - C) @ Rv.T
    uv = (Xc @ Kv.T)[:, :2] / (Xc @ Kv.T)[:, 2:]
    r = np.hypot(*(uv - uv.mean(0)).T)
    assert r.std() / r.mean() < 0.01
    assert abs(2 * r.mean() * 0.2 - 10.0) < 0.3
    out = warp_homography(np.ones((512, 512)), H, shape)
    assert out.shape == shape and np.isfinite(out).mean() > 0.3


def test_match_craters_one_to_one():
    det = np.array([[10.0, 10], [10.5, 10], [50, 50]])
    tru = np.array([[10.2, 10.1], [80, 80]])
    p = match_craters(det, [10, 10, 10], tru, [10, 10])
    assert p.tolist() == [[0, 0]]


def test_real_apollo_frame_against_the_catalogue(tmp_path):
    """AS15-M-0297: most catalogue craters >= 10 px are found (true pose, SPICE-level error)."""
    from bench.bench_detect import real_truth, run_pipeline

    res, uv, d, info, _ = run_pipeline(REPO / "sample_images" / "AS15-M-0297.png", tmp_path)
    assert res.status in ("partial", "fixed", "ok")
    t_uv, t_d, _ = real_truth("AS15-M-0297")
    s = score(uv, d, t_uv, t_d)
    assert s["n_true"] >= 25
    assert s["recall"] >= 0.6
    assert s["diameter_err_pct_median"] <= 8.0
    meta = json.loads(next(tmp_path.glob("*/02_detect/v*/detect.json")).read_text())
    assert meta["n_detected"] == len(uv)
    # the centres' offset from the SPICE projections is a shift of the whole frame (about 10
    # px, away from the Sun): the same for small and large craters, i.e. the pose's error, not
    # a shading bias of the detector (which would grow with the diameter)
    off = sun_frame_offsets(uv, d, t_uv, t_d, sun_azimuth_deg=meta["sun_azimuth_deg"])
    assert off["n"] >= 15
    assert -14.0 < off["along_const_px"] < -6.0
    assert abs(off["along_slope"]) < 0.1


@pytest.mark.parametrize("az,el", [(140.0, 20.0), (0.0, 15.0)])
def test_no_along_sun_centre_bias_under_a_low_sun(az, el):
    """Centres are not pulled towards or away from the Sun (incidence 70-75 deg)."""
    rng = np.random.default_rng(11)
    cr = random_craters((512, 512), 50, min_diameter_px=10, max_diameter_px=120, rng=rng)
    img = crater_scene((512, 512), cr, sun_azimuth_deg=az, sun_elevation_deg=el,
                       roughness=0.4, noise=0.02, albedo_variation=0.05, seed=3)
    det = detect_craters(img, sun_azimuth_deg=az, sun_elevation_deg=el)
    off = sun_frame_offsets(np.c_[det.u_px, det.v_px], det.diameter_px, cr[:, :2], cr[:, 2],
                            sun_azimuth_deg=az)
    assert off["n"] >= 40
    assert abs(off["along_median_px"]) < 0.25
    assert abs(off["across_median_px"]) < 0.25
    assert abs(off["along_median_frac_d"]) < 0.01


def test_sun_frame_offsets_tell_a_shift_from_a_bias():
    rng = np.random.default_rng(2)
    t_uv = rng.uniform(50, 950, (40, 2))
    t_d = rng.uniform(10, 150, 40)
    sun = np.array([0.0, 1.0])  # towards +v (azimuth 90 deg)
    shifted = sun_frame_offsets(t_uv + 5.0 * sun, t_d, t_uv, t_d, sun_azimuth_deg=90.0)
    assert shifted["n"] == 40
    assert shifted["along_const_px"] == pytest.approx(5.0)
    assert shifted["along_slope"] == pytest.approx(0.0, abs=1e-9)
    assert shifted["across_median_px"] == pytest.approx(0.0, abs=1e-9)
    biased = sun_frame_offsets(t_uv - 0.03 * t_d[:, None] * sun, t_d, t_uv, t_d,
                               sun_azimuth_deg=90.0)
    assert biased["along_slope"] == pytest.approx(-0.03)
    assert biased["along_const_px"] == pytest.approx(0.0, abs=1e-9)
    assert biased["along_median_frac_d"] == pytest.approx(-0.03)
    with pytest.raises(ValueError):
        sun_frame_offsets(t_uv, t_d[:3], t_uv, t_d, sun_azimuth_deg=0.0)


def test_fit_logistic_recovers_known_weights():
    from pipeline.evaluate.detect_eval import fit_logistic

    rng = np.random.default_rng(5)
    X = np.c_[np.ones(20000), rng.normal(size=(20000, 2))]
    w = np.array([-1.0, 2.0, -3.0])
    y = rng.uniform(size=20000) < 1.0 / (1.0 + np.exp(-(X @ w)))
    est = fit_logistic(X, y, prior_sigma=100.0)
    assert np.allclose(est, w, atol=0.15)
    with pytest.raises(ValueError, match=r"\(N, K\)"):
        fit_logistic(X, y[:10])


def test_confidence_grows_with_the_rim_evidence():
    from pipeline.detect.crater_detection import CONFIDENCE_FEATURES, rim_confidence

    agree = np.linspace(0.1, 1.0, 10)
    kw = dict(ncc=np.full(10, 0.5), amplitude=np.ones(10), vote=np.full(10, 0.5),
              diameter_px=np.full(10, 30.0), from_votes=np.zeros(10), balance=agree * 0.8,
              contrast=np.full(10, 3.0))
    c = rim_confidence(agreement=agree, **kw)
    assert np.all((c > 0) & (c < 1)) and np.all(np.diff(c) > 0)
    with pytest.raises(ValueError, match="weights"):
        rim_confidence(agreement=agree, weights=np.zeros(len(CONFIDENCE_FEATURES) - 1), **kw)


def test_benchmark_pools_errors_over_matches_and_bins_depth():
    """bench_detect's aggregate: centre error pooled over every match (not a median of
    per-image medians); by_depth_ratio: recall per depth/diameter bin."""
    from bench.bench_detect import aggregate, by_depth_ratio
    from pipeline.evaluate.detect_eval import score

    t_uv = np.array([[100.0, 100.0], [300.0, 300.0], [500.0, 500.0]])
    t_d = np.array([40.0, 40.0, 40.0])
    rows = []
    for shift, n in ((0.1, 3), (3.0, 1)):  # 3 matches off by 0.1 px, 1 by 3 px
        uv = t_uv[:n] + [shift, 0.0]
        s = score(uv, t_d[:n], t_uv[:n], t_d[:n])
        rows.append({"ours": s, "baseline": s, "s_per_mpx": 1.0, "baseline_s_per_mpx": 1.0,
                     "_depth": (np.array([0.03, 0.12, 0.2])[:n], np.ones(n, bool))})
    a = aggregate(rows)
    assert a["n_matched"] == 4
    assert a["centre_err_px_median"] == pytest.approx(0.1)  # pooled: 0.1, 0.1, 0.1, 3.0
    assert a["centre_err_px_median_of_images"] == pytest.approx(1.55)  # (0.1 + 3.0) / 2
    bins = by_depth_ratio(rows)
    assert [b["n_true"] for b in bins] == [2, 0, 0, 1, 1]
    assert bins[0]["recall"] == 1.0 and np.isnan(bins[1]["recall"])


def test_pooled_rate_ci_resamples_whole_images():
    """The interval holds the pooled rate, narrows with agreeing images, widens with images
    that disagree (the variation a per-crater binomial interval would miss), is seeded."""
    from pipeline.evaluate.detect_eval import pooled_rate_ci

    same = pooled_rate_ci([8] * 10, [10] * 10)
    assert same == (pytest.approx(0.8), pytest.approx(0.8))
    hits, totals = [10, 0, 9, 1, 10, 0, 8, 2], [10] * 8  # pooled 0.5, images 0 or 1
    lo, hi = pooled_rate_ci(hits, totals, seed=3)
    assert lo < 0.5 < hi and hi - lo > 0.3
    assert pooled_rate_ci(hits, totals, seed=3) == (lo, hi)
    assert all(np.isnan(pooled_rate_ci([1], [2])))
    with pytest.raises(ValueError, match="equal 1-D shapes"):
        pooled_rate_ci([1, 2], [3])


@pytest.mark.parametrize("az", [0.0, 75.0, 200.0, 305.0])
def test_sun_azimuth_from_the_craters(az):
    """estimate_sun_azimuth on crater_scene images lit from a known azimuth, 25 deg high:
    by the two ends of the shading axis (the default), and by the 12 evenly spaced azimuths
    (``axis_min_coherence=inf``), the same answer."""
    from pipeline.detect.crater_detection import estimate_sun_azimuth, shading_axis

    rng = np.random.default_rng(int(az))
    cr = random_craters((600, 600), 40, min_diameter_px=10, max_diameter_px=80, rng=rng)
    img = crater_scene((600, 600), cr, sun_azimuth_deg=az, sun_elevation_deg=25.0,
                       noise=0.02, seed=2)
    axis, coherence = shading_axis(img)
    assert abs((axis - az + 90) % 180 - 90) < 3 and coherence > 0.3
    est, tried, scores = estimate_sun_azimuth(img, sun_elevation_deg=25.0)
    assert abs((est - az + 180) % 360 - 180) < 8
    assert tried.shape == scores.shape == (2,)
    # (the axis of the image reduced to 300 px: within a degree of the full one's)
    assert abs((tried[0] - axis + 90) % 180 - 90) < 1
    assert abs(tried[1] - tried[0]) == pytest.approx(180)
    # lit from the opposite side, the rims disagree with the Sun: (almost) nothing detected
    assert scores.max() > 3 * scores.min()
    est12, tried12, scores12 = estimate_sun_azimuth(img, sun_elevation_deg=25.0,
                                                    axis_min_coherence=np.inf)
    assert abs((est12 - az + 180) % 360 - 180) < 8
    assert tried12.shape == scores12.shape == (12,)
    assert scores12.max() > 4 * scores12[(np.argmax(scores12) + 6) % 12]


def test_shading_axis_of_texture_without_a_sun():
    """Gradients in every direction: no axis to speak of (coherence near 0), and the
    estimate then tries the evenly spaced azimuths; a ramp is one direction (coherence 1);
    no valid pixel, or a constant: NaN and 0."""
    from pipeline.detect.crater_detection import estimate_sun_azimuth, shading_axis

    rng = np.random.default_rng(0)
    assert shading_axis(rng.normal(size=(200, 200)))[1] < 0.05
    axis, coherence = shading_axis(np.add.outer(np.zeros(40), np.arange(50.0)))
    assert axis == pytest.approx(0.0) and coherence == pytest.approx(1.0)
    assert shading_axis(np.add.outer(np.arange(40.0), np.zeros(50)))[0] == pytest.approx(90.0)
    for blank in (np.full((30, 30), 2.0), np.full((30, 30), np.nan)):
        a, c = shading_axis(blank)
        assert np.isnan(a) and c == 0.0
    with pytest.raises(ValueError):
        shading_axis(np.zeros((10, 10)), np.ones((5, 5), bool))
    _, tried, _ = estimate_sun_azimuth(rng.normal(size=(200, 200)), sun_elevation_deg=25.0)
    assert tried.shape == (12,)


def test_sun_azimuth_of_a_blank_image_is_nan():
    from pipeline.detect.crater_detection import estimate_sun_azimuth

    est, _, scores = estimate_sun_azimuth(np.full((100, 100), 3.0), sun_elevation_deg=20.0)
    assert np.isnan(est) and (scores == 0).all()
    with pytest.raises(ValueError):
        estimate_sun_azimuth(np.zeros((4, 4, 3)), sun_elevation_deg=20.0)
