"""Tests of pipeline.resect.refine on synthetic views with a known pose and planted errors:
data snooping drops a planted outlier, re-admission takes back a match beyond RANSAC's
threshold that the noise model explains, re-association finds withheld pairs, ``Matches``
keeps its rows aligned, the checks and the bound of a clean view."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.evaluate.synthetic_views import intrinsics, random_crater_field, view_pose
from pipeline.resect.noise import NoiseModel
from pipeline.resect.refine import (
    Matches,
    Observations,
    ResectOptions,
    fix_checks,
    nadir_gsd_km,
    pose_bound,
    position_precision,
    resect,
)
from pipeline.resect.resection import project_points, rotation_angle_deg

W = H = 1012
F_PX = 672.2
K = intrinsics(F_PX, W, H)
SIGMA_PX = 0.5
#: the synthetic catalogue is exact and the detections are projected centres with 0.5 px noise
EXACT = NoiseModel(sigma_px=SIGMA_PX, sigma_rel=0.0, sigma_border_rel=0.0, cat_sigma_km=1e-6,
                   cat_sigma_xy_rel=0.0, cat_sigma_h_floor_km=1e-6, cat_sigma_h_rel=0.0,
                   cat_rim_height_rel=0.0)
OPTS = ResectOptions(noise=EXACT, rim_centre_correction=False)


def _scene(seed: int = 7, n_cat: int = 80):
    """A camera 110 km above (-20, 145), a crater field under it, the exact projections of
    the craters in the image (margin 30 px) with 0.5 px Gaussian noise."""
    rng = np.random.default_rng(seed)
    R, C = view_pose(-20.0, 145.0, 110.0, yaw_deg=30.0, tilt_deg=(3.0, -2.0))
    xyz, D = random_crater_field(n_cat, -20.0, 145.0, 110.0, d_min_km=2.0, d_max_km=20.0,
                                 rng=rng)
    t = -R @ C
    uv, z = project_points(K, R, t, xyz)
    seen = np.flatnonzero((z > 0) & np.all((uv > 30) & (uv < W - 30), axis=1))
    det_uv = uv[seen] + rng.normal(0.0, SIGMA_PX, (len(seen), 2))
    det_d = D[seen] * F_PX / z[seen]
    obs = Observations(det_uv=det_uv, det_uv_raw=det_uv.copy(), det_diameter_px=det_d,
                       cat_xyz_km=xyz, cat_diameter_km=D,
                       cat_ids=np.array([f"C{i}" for i in range(n_cat)], dtype=object),
                       K=K, width=W, height=H)
    return SimpleNamespace(R=R, C=C, t=t, obs=obs, truth=seen)


def _nearest_at_pose(det_uv, det_d_px, cat_xyz, cat_d_km, K, R, C, *, width, height,
                     max_error_px, size_log_gate, error_rel, rim_centre):
    """An independent one-to-one matcher at a known pose: nearest projected crater within
    ``max_error_px``, each detection and crater once (the test's oracle of guided matching)."""
    uv, z = project_points(K, R, -R @ C, cat_xyz)
    inside = np.flatnonzero((z > 0) & np.all((uv >= 0) & (uv <= [width, height]), axis=1))
    pairs, used = [], set()
    for i, p in enumerate(det_uv):
        d = np.linalg.norm(uv[inside] - p, axis=1)
        j = int(np.argmin(d))
        if d[j] <= max_error_px and inside[j] not in used:
            used.add(int(inside[j]))
            pairs.append((i, int(inside[j])))
    return np.array(pairs, int).reshape(-1, 2)


def test_a_clean_view_gives_the_true_pose_within_its_covariance_and_passes_every_check():
    sc = _scene()
    n = len(sc.truth)
    assert n >= 30
    res = resect(sc.obs, np.arange(n), sc.truth, options=OPTS)
    # snooping tests each point at 1e-3: a clean view of n points loses one with p ~ n / 1000
    assert res and res.matches.n_inliers >= n - 1
    # the error (phi, C) of the pose in its covariance: R_est = Exp(phi) R_true
    phi = Rotation.from_matrix(res.est.R @ sc.R.T).as_rotvec()
    err = np.r_[phi, res.est.center_km - sc.C]
    assert err @ np.linalg.solve(res.est.cov, err) < 22.5  # chi2(6) at 99.9 %
    assert np.linalg.norm(err[3:]) < 0.5 and rotation_angle_deg(res.est.R, sc.R) < 0.2
    checks = fix_checks(res, sc.obs, prior_center_km=sc.C + [1.0, -1.0, 0.5],
                        prior_position_sigma_km=5.0, prior_R=sc.R, prior_attitude_sigma_deg=1.0,
                        options=OPTS)
    assert {c.name for c in checks} >= {"inliers", "spread", "residuals_chi2", "prior_position",
                                        "prior_attitude", "position_sigma", "conditioning"}
    assert all(c.passed for c in checks), [c for c in checks if not c.passed]
    crlb = pose_bound(res, K, options=OPTS)
    assert 0.5 < np.trace(res.est.cov[3:, 3:]) / np.trace(crlb[3:, 3:]) < 2.0
    assert nadir_gsd_km(sc.C, K) == pytest.approx(110.0 / F_PX, rel=1e-3)
    assert nadir_gsd_km(sc.C, K, radius_km=1737.4 - 10.0) == pytest.approx(120.0 / F_PX, rel=1e-3)


def test_data_snooping_drops_a_planted_outlier_inside_ransacs_threshold():
    sc = _scene()
    n = len(sc.truth)
    k = 5
    obs = replace(sc.obs, det_uv=sc.obs.det_uv + np.where(np.arange(n)[:, None] == k,
                                                          [3.0, 0.0], 0.0))
    res = resect(obs, np.arange(n), sc.truth, options=OPTS)
    assert res and not res.matches.inliers[k] and res.n_snooped >= 1
    assert res.matches.n_inliers >= n - 2  # the others stay
    # without snooping the 6-sigma point (3 px < RANSAC's 4 px) stays in
    kept = resect(obs, np.arange(n), sc.truth, options=replace(OPTS, snoop_alpha=0.0))
    assert kept.matches.inliers[k] and kept.n_snooped == 0


def test_readmission_takes_back_a_match_the_noise_model_explains():
    sc = _scene()
    n = len(sc.truth)
    k = 3
    # one large detection, 6 px off: beyond RANSAC's 4 px, but 1.5 sigma of its own noise
    d_px = sc.obs.det_diameter_px.copy()
    d_px[k] = 200.0
    obs = replace(sc.obs, det_diameter_px=d_px,
                  det_uv=sc.obs.det_uv + np.where(np.arange(n)[:, None] == k, [0.0, 6.0], 0.0))
    opts = replace(OPTS, noise=replace(EXACT, sigma_rel=0.02))  # 4.0 px at 200 px
    res = resect(obs, np.arange(n), sc.truth, options=opts)
    assert res and res.matches.inliers[k] and res.n_readmitted >= 1
    off = resect(obs, np.arange(n), sc.truth, options=replace(opts, readmit_alpha=0.0))
    assert not off.matches.inliers[k] and off.n_readmitted == 0


def test_reassociation_finds_the_withheld_pairs():
    sc = _scene()
    n = len(sc.truth)
    withheld = np.array([2, 9, 17])
    given = np.setdiff1d(np.arange(n), withheld)
    res = resect(sc.obs, given, sc.truth[given], options=OPTS, match_at_pose=_nearest_at_pose)
    assert res and res.n_reassociated == len(withheld)
    m = res.matches
    back = {int(d): int(c) for d, c in zip(m.det[len(given):], m.cat[len(given):], strict=True)}
    assert back == {int(d): int(sc.truth[d]) for d in withheld}  # each with its own crater
    assert m.inliers[len(given):].all()
    assert list(m.ids[len(given):]) == [f"C{back[int(d)]}" for d in m.det[len(given):]]
    # without a matcher (or with re-association off) nothing comes back
    assert resect(sc.obs, given, sc.truth[given], options=OPTS).n_reassociated == 0
    off = resect(sc.obs, given, sc.truth[given], options=replace(OPTS, reassociate=False),
                 match_at_pose=_nearest_at_pose)
    assert off.n_reassociated == 0 and len(off.matches) == len(given)


def test_too_few_matches_give_a_falsy_resection_with_its_reason():
    sc = _scene()
    res = resect(sc.obs, np.arange(3), sc.truth[:3], options=OPTS)
    assert not res and res.reason and res.matches is None


def test_matches_keep_their_rows_aligned():
    sc = _scene()
    n = len(sc.truth)
    m = sc.obs.matches(np.arange(n), sc.truth, noise=EXACT)
    assert len(m) == n and m.inliers.all()
    np.testing.assert_array_equal(m.uv_det, sc.obs.det_uv)
    np.testing.assert_array_equal(m.xyz_km, sc.obs.cat_xyz_km[sc.truth])
    perm = np.random.default_rng(0).permutation(n)
    p = m.take(perm)
    for name in ("det", "cat", "ids", "uv_det", "xyz_km", "diameter_km", "sigma_px"):
        np.testing.assert_array_equal(getattr(p, name), getattr(m, name)[perm])
    # each row still pairs its detection with its own crater
    np.testing.assert_array_equal(p.uv_det, sc.obs.det_uv[p.det])
    np.testing.assert_array_equal(p.xyz_km, sc.obs.cat_xyz_km[p.cat])
    both = m.take(perm[:5]).concat(m.take(perm[5:]))
    np.testing.assert_array_equal(both.det, perm)
    np.testing.assert_array_equal(both.xyz_km, sc.obs.cat_xyz_km[sc.truth[perm]])
    at = m.at_pose(K, sc.R, sc.t, rim_centre=True)
    assert np.all(np.isfinite(at.cov_px)) and np.any(at.offset_px != 0)
    np.testing.assert_allclose(at.uv, at.uv_det - at.offset_px)
    with pytest.raises(ValueError, match="rows"):
        m.with_columns(inliers=np.ones(n - 1, bool))
    with pytest.raises(ValueError, match="rows"):
        Matches(**{**{f: getattr(m, f) for f in m.__dataclass_fields__}, "det": m.det[:-1]})


def test_options_from_a_config_section_take_its_fields_by_name():
    section = SimpleNamespace(min_inliers=12, sigma_px=0.8, snoop_alpha=0.0, unrelated=1)
    opts = ResectOptions.from_config(section)
    assert opts.min_inliers == 12 and opts.snoop_alpha == 0.0
    assert opts.noise == NoiseModel(sigma_px=0.8)
    assert opts.readmit_rounds == ResectOptions.readmit_rounds
    assert ResectOptions.from_config(SimpleNamespace()) == ResectOptions()


def _checks(res, sc, opts, *, prior_sigma_km=5.0, prior_offset_km=(1.0, -1.0, 0.5)):
    return {c.name: c for c in fix_checks(
        res, sc.obs, prior_center_km=sc.C + np.asarray(prior_offset_km),
        prior_position_sigma_km=prior_sigma_km, prior_R=sc.R, prior_attitude_sigma_deg=1.0,
        options=opts)}


#: each check, the option that sets its limit, and whether the value must stay at or above it
#: (a count, an area or a p-value) or at or below it (a sigma or a condition number)
LIMITS = {"inliers": ("min_inliers", "min"), "spread": ("min_hull_fraction", "min"),
          "residuals_chi2": ("chi2_alpha", "min"), "prior_position": ("prior_alpha", "min"),
          "prior_attitude": ("prior_alpha", "min"),
          "position_sigma": ("max_position_sigma_km", "max"),
          "conditioning": ("max_condition", "max"), "bias": ("bias_alpha", "min")}


@pytest.mark.parametrize("name", sorted(LIMITS))
def test_each_check_passes_at_its_limit_and_fails_just_beyond(name):
    option, side = LIMITS[name]
    sc = _scene()
    n = len(sc.truth)
    opts = replace(OPTS, bias_sigma_px=2.0) if name == "bias" else OPTS
    res = resect(sc.obs, np.arange(n), sc.truth, options=opts)
    value = _checks(res, sc, opts)[name].value
    assert 0 < value < np.inf
    if option == "min_inliers":
        at, beyond = int(value), int(value) + 1
    else:
        at, beyond = value, value * (1 + 1e-9 if side == "min" else 1 - 1e-9)
    at_limit = _checks(res, sc, replace(opts, **{option: at}))[name]
    assert at_limit.passed and at_limit.threshold == pytest.approx(at)
    assert not _checks(res, sc, replace(opts, **{option: beyond}))[name].passed


def test_the_sigma_cap_in_gsd_and_the_prior_share_have_their_boundaries():
    sc = _scene()
    n = len(sc.truth)
    res = resect(sc.obs, np.arange(n), sc.truth, options=OPTS)
    smax = float(np.sqrt(np.linalg.eigvalsh(res.est.cov[3:, 3:]).max()))
    gsd = nadir_gsd_km(res.est.center_km, K)
    ch = _checks(res, sc, OPTS)
    assert ch["position_sigma"].value == pytest.approx(smax, rel=1e-12)
    assert ch["position_sigma"].threshold == OPTS.max_position_sigma_km  # the GSD cap is off
    # the GSD cap, when set: its limit is that many nadir GSDs
    k = smax / gsd
    assert _checks(res, sc, replace(OPTS, max_position_sigma_gsd=k * (1 + 1e-9)))[
        "position_sigma"].passed
    capped = _checks(res, sc, replace(OPTS, max_position_sigma_gsd=k * (1 - 1e-9)))
    assert not capped["position_sigma"].passed
    assert capped["position_sigma"].threshold == pytest.approx(k * gsd)
    # a fix must improve on its prior: at most half the prior's sigma, so a prior of
    # 2 smax is just enough and one a little tighter is not
    just = _checks(res, sc, OPTS, prior_sigma_km=2 * smax * (1 + 1e-9))["sigma_vs_prior"]
    assert just.passed and just.value == pytest.approx(smax)
    assert just.threshold == pytest.approx(smax * (1 + 1e-9))
    assert not _checks(res, sc, OPTS, prior_sigma_km=2 * smax * (1 - 1e-9))[
        "sigma_vs_prior"].passed
    # a prior far off fails its own check, the geometry of the estimate unchanged
    off = _checks(res, sc, OPTS, prior_sigma_km=0.5, prior_offset_km=(3.0, 0.0, 0.0))
    assert not off["prior_position"].passed and off["spread"].passed


def test_a_degenerate_spread_fails_its_check():
    """Matches all in one corner: the convex hull under 5 % of the image."""
    sc = _scene(n_cat=600)
    uv = sc.obs.det_uv
    corner = np.flatnonzero(np.all(uv < [250.0, 250.0], axis=1))
    assert len(corner) >= 10
    res = resect(sc.obs, corner, sc.truth[corner], options=OPTS)
    ch = _checks(res, sc, OPTS)
    assert not ch["spread"].passed and ch["spread"].value < 0.05


def test_declared_precision_holds_over_views_nees_and_axes():
    """30 views (seeds): the position NEES averages 3 (3 dof) and the errors along, across
    and radially have an RMS of 1 in their declared sigmas."""
    nees, z = [], []
    for seed in range(100, 130):
        sc = _scene(seed=seed)
        n = len(sc.truth)
        res = resect(sc.obs, np.arange(n), sc.truth, options=OPTS)
        cov = res.est.cov[3:, 3:]
        e = res.est.center_km - sc.C
        nees.append(float(e @ np.linalg.solve(cov, e)))
        p = position_precision(cov, res.est.center_km, res.est.R,
                               gsd_km=nadir_gsd_km(res.est.center_km, K))
        up = res.est.center_km / np.linalg.norm(res.est.center_km)
        a = res.est.R[0] - (res.est.R[0] @ up) * up
        a /= np.linalg.norm(a)
        axes = {"along_track": a, "cross_track": np.cross(up, a), "radial": up}
        z.append([e @ v / p["sigma_km"][k] for k, v in axes.items()])
        assert p["sigma_max_km"] >= max(p["sigma_km"].values()) - 1e-12
    assert 2.0 < np.mean(nees) < 4.3, np.mean(nees)
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((0.6 < rms) & (rms < 1.4)), rms


def test_precision_axes_follow_the_track_axis():
    R = np.eye(3)
    C = np.array([0.0, 0.0, 1837.4])  # above the north pole: up is +z
    cov = np.diag([0.04, 0.09, 0.01])  # sigma 0.2 km along x, 0.3 along y, 0.1 radial
    pu = position_precision(cov, C, R, gsd_km=0.1, track_axis="u")
    assert pu["sigma_km"] == pytest.approx({"along_track": 0.2, "cross_track": 0.3,
                                            "radial": 0.1})
    assert pu["sigma_gsd"]["cross_track"] == pytest.approx(3.0)
    assert pu["sigma_max_km"] == pytest.approx(0.3)
    pv = position_precision(cov, C, R, gsd_km=0.1, track_axis="v")
    assert pv["sigma_km"]["along_track"] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="track_axis"):
        position_precision(cov, C, R, gsd_km=0.1, track_axis="x")
