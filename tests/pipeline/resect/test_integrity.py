"""The integrity decisions of pipeline.resect.resection.integrity_checks, value by value,
against quantities computed here: the chi2 tail from scipy.stats (the library uses
scipy.special), the convex hull of a known polygon by the shoelace formula, the Mahalanobis
distance to the prior, the rotation angle, the largest sigma from the eigenvalues, and the
condition number from the singular values; each decision at its threshold and just beyond
(issue 31: nothing pinned the boundaries)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from pipeline.resect.resection import (
    PoseEstimate,
    hull_fraction,
    integrity_checks,
    project_points,
    rotation_angle_deg,
)

W, H = 1000, 800
K = np.array([[900.0, 0.0, 510.0], [0.0, 880.0, 395.0], [0.0, 0.0, 1.0]])


def _scene(n=30, seed=0, noise_px=1.0):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec([0.02, -0.01, 0.3]).as_matrix()
    C = np.array([0.0, 0.0, -100.0])
    t = -R @ C
    uv_true = np.column_stack([rng.uniform(50, W - 50, n), rng.uniform(50, H - 50, n)])
    rays = np.column_stack([(uv_true[:, 0] - K[0, 2]) / K[0, 0],
                            (uv_true[:, 1] - K[1, 2]) / K[1, 1], np.ones(n)])
    depth = rng.uniform(95, 105, n)
    X = (rays * depth[:, None] - t) @ R  # world points on those rays
    r = rng.normal(0, noise_px, (n, 2))
    cov = np.diag([1e-4, 2e-4, 1.5e-4, 0.04, 0.09, 0.01])  # largest position sigma 0.3 km
    est = PoseEstimate(R=R, t=t, inliers=np.ones(n, bool), cov=cov, success=True)
    return est, uv_true + r, X, R, C


def _by_name(checks):
    return {c.name: c for c in checks}


def test_every_value_equals_its_hand_computation():
    est, uv, X, R, C = _scene()
    n = len(uv)
    prior_C = C + np.array([3.0, -2.0, 1.0])
    prior_R = Rotation.from_rotvec([0.0, 0.0, np.radians(0.7)]).as_matrix() @ R
    checks = _by_name(integrity_checks(
        est, uv, X, K, width=W, height=H, sigma_px=1.0, prior_center_km=prior_C,
        prior_position_sigma_km=5.0, prior_R=prior_R, prior_attitude_sigma_deg=1.0))
    assert list(checks) == ["inliers", "spread", "residuals_chi2", "prior_position",
                            "prior_attitude", "position_sigma", "conditioning"]
    assert checks["inliers"].value == n and checks["inliers"].threshold == 8
    # chi2 of the residuals with 2n - 6 dof, its tail by scipy.stats
    proj = project_points(K, R, -R @ C, X)[0]
    chi2 = float(np.sum((uv - proj) ** 2))
    assert checks["residuals_chi2"].value == pytest.approx(stats.chi2.sf(chi2, 2 * n - 6),
                                                           rel=1e-9)
    # prior: (d^T (cov_c + s^2 I)^-1 d) with 3 dof
    d = est.center_km - prior_C
    m2 = d @ np.linalg.solve(est.cov[3:, 3:] + 25.0 * np.eye(3), d)
    assert checks["prior_position"].value == pytest.approx(stats.chi2.sf(m2, 3), rel=1e-9)
    assert checks["prior_attitude"].value == pytest.approx(stats.chi2.sf(0.7**2, 3), rel=1e-6)
    assert checks["position_sigma"].value == pytest.approx(0.3, rel=1e-12)
    # conditioning: the Jacobian of the hand projection, whitened, columns scaled to unit norm
    h = 1e-6
    J = np.zeros((2 * n, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        Rp = Rotation.from_rotvec(e[:3]).as_matrix() @ R
        Rm = Rotation.from_rotvec(-e[:3]).as_matrix() @ R
        up = project_points(K, Rp, -Rp @ (C + e[3:]), X)[0]
        um = project_points(K, Rm, -Rm @ (C - e[3:]), X)[0]
        J[:, k] = ((up - um) / (2 * h)).reshape(-1)
    Js = J / np.linalg.norm(J, axis=0)
    sv = np.linalg.svd(Js, compute_uv=False)
    assert checks["conditioning"].value == pytest.approx(sv[0] / sv[-1], rel=1e-4)
    assert all(c.passed for c in checks.values())


def test_hull_fraction_of_a_known_polygon():
    square = np.array([[100.0, 100.0], [600.0, 100.0], [600.0, 500.0], [100.0, 500.0],
                       [300.0, 300.0]])  # an interior point changes nothing
    assert hull_fraction(square, width=W, height=H) == pytest.approx(500 * 400 / (W * H))
    tri = np.array([[0.0, 0.0], [W, 0.0], [0.0, H]])
    assert hull_fraction(tri, width=W, height=H) == pytest.approx(0.5)
    assert hull_fraction(tri[:2], width=W, height=H) == 0.0
    line = np.column_stack([np.linspace(0, 100, 5), np.linspace(0, 50, 5)])
    assert hull_fraction(line, width=W, height=H) == 0.0


def test_rotation_angle_of_a_known_rotation():
    R = Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix()
    Q = Rotation.from_rotvec(np.radians(2.5) * np.array([0.6, 0.0, 0.8])).as_matrix() @ R
    assert rotation_angle_deg(Q, R) == pytest.approx(2.5, rel=1e-9)
    assert rotation_angle_deg(R, R) == pytest.approx(0.0, abs=1e-7)


def test_each_decision_passes_at_its_threshold_and_fails_just_beyond():
    est, uv, X, R, C = _scene()
    n = len(uv)
    kw = dict(width=W, height=H, sigma_px=1.0)
    base = _by_name(integrity_checks(est, uv, X, K, **kw))
    for name, option, value in (("inliers", "min_inliers", float(n)),
                                ("spread", "min_hull_fraction", base["spread"].value),
                                ("residuals_chi2", "chi2_alpha", base["residuals_chi2"].value)):
        at = _by_name(integrity_checks(est, uv, X, K, **kw, **{option: value}))[name]
        assert at.passed and at.threshold == value
        beyond = np.nextafter(value, np.inf) if name != "inliers" else n + 1
        assert not _by_name(integrity_checks(est, uv, X, K, **kw, **{option: beyond}))[name].passed
    for name, option in (("position_sigma", "max_position_sigma_km"),
                         ("conditioning", "max_condition")):
        value = base[name].value
        assert _by_name(integrity_checks(est, uv, X, K, **kw, **{option: value}))[name].passed
        below = np.nextafter(value, -np.inf)
        assert not _by_name(integrity_checks(est, uv, X, K, **kw, **{option: below}))[name].passed
    # the priors at their p-value
    prior = dict(prior_center_km=C + [4.0, 0.0, 0.0], prior_position_sigma_km=2.0,
                 prior_R=Rotation.from_rotvec([0.0, np.radians(2.0), 0.0]).as_matrix() @ R,
                 prior_attitude_sigma_deg=1.0)
    got = _by_name(integrity_checks(est, uv, X, K, **kw, **prior))
    for name in ("prior_position", "prior_attitude"):
        p = got[name].value
        assert 0 < p < 0.5
        assert _by_name(integrity_checks(est, uv, X, K, **kw, **prior, prior_alpha=p))[name].passed
        assert not _by_name(integrity_checks(est, uv, X, K, **kw, **prior,
                                             prior_alpha=np.nextafter(p, 1.0)))[name].passed


def test_too_few_inliers_and_outliers_are_refused():
    est, uv, X, R, C = _scene(n=12)
    inl = np.ones(12, bool)
    inl[5:] = False
    few = PoseEstimate(R=est.R, t=est.t, inliers=inl, cov=est.cov, success=True)
    checks = _by_name(integrity_checks(few, uv, X, K, width=W, height=H))
    assert checks["inliers"].value == 5 and not checks["inliers"].passed
    # residuals of 3 px under a 1 px model: chi2 ~ 9 (2n - 6): p far below 1e-4
    est, uv, X, R, C = _scene(n=40, noise_px=3.0)
    bad = _by_name(integrity_checks(est, uv, X, K, width=W, height=H, sigma_px=1.0))
    assert not bad["residuals_chi2"].passed and bad["residuals_chi2"].value < 1e-10
    ok = _by_name(integrity_checks(est, uv, X, K, width=W, height=H, sigma_px=3.0))
    assert ok["residuals_chi2"].passed
    # an inlier mask of the wrong length counts no inliers
    wrong = PoseEstimate(R=est.R, t=est.t, inliers=np.ones(3, bool), cov=est.cov, success=True)
    assert _by_name(integrity_checks(wrong, uv, X, K, width=W, height=H))["inliers"].value == 0


def test_full_image_covariances_and_a_common_bias():
    est, uv, X, R, C = _scene(n=25, noise_px=0.0)
    n = len(uv)
    rng = np.random.default_rng(3)
    A = rng.normal(0, 0.4, (n, 2, 2))
    cov_px = A @ np.transpose(A, (0, 2, 1)) + 0.5 * np.eye(2)
    e = np.einsum("nij,nj->ni", np.linalg.cholesky(cov_px), rng.normal(0, 1, (n, 2)))
    bias = np.array([2.0, -1.5])
    uv_b = uv + e + bias
    got = _by_name(integrity_checks(est, uv_b, X, K, width=W, height=H, cov_px=cov_px,
                                    bias_px=bias))
    m2 = np.einsum("ni,nij,nj->", e, np.linalg.inv(cov_px), e)
    assert got["residuals_chi2"].value == pytest.approx(stats.chi2.sf(m2, 2 * n - 8), rel=1e-9)
    with pytest.raises(ValueError, match="cov_px"):
        integrity_checks(est, uv, X, K, width=W, height=H, cov_px=cov_px[:-1])


def test_sigmas_other_than_one_and_the_defaults_reported_in_each_check():
    est, uv, X, R, C = _scene(noise_px=2.0)
    n = len(uv)
    prior_R = Rotation.from_rotvec([np.radians(1.2), 0.0, 0.0]).as_matrix() @ R
    got = _by_name(integrity_checks(est, uv, X, K, width=W, height=H, sigma_px=2.0,
                                    prior_center_km=C + [1.0, 0.0, 0.0],
                                    prior_position_sigma_km=3.0, prior_R=prior_R,
                                    prior_attitude_sigma_deg=2.0))
    proj = project_points(K, R, -R @ C, X)[0]
    chi2 = float(np.sum(((uv - proj) / 2.0) ** 2))
    assert got["residuals_chi2"].value == pytest.approx(stats.chi2.sf(chi2, 2 * n - 6), rel=1e-9)
    assert got["prior_attitude"].value == pytest.approx(stats.chi2.sf((1.2 / 2.0) ** 2, 3),
                                                        rel=1e-6)
    # the conditioning of the whitened Jacobian does not depend on a common sigma
    one = _by_name(integrity_checks(est, uv, X, K, width=W, height=H, sigma_px=1.0))
    assert got["conditioning"].value == pytest.approx(one["conditioning"].value, rel=1e-9)
    # per-point sigmas: one point 10x noisier weighs less, the whitened columns change
    sig = np.full(n, 2.0)
    sig[0] = 20.0
    per = _by_name(integrity_checks(est, uv, X, K, width=W, height=H, sigma_px=sig))
    assert per["conditioning"].value != pytest.approx(got["conditioning"].value, rel=1e-6)
    # the defaults: 1 px, 8 inliers, 5 % spread, alpha 1e-4, 5 km, condition 1e10
    d = _by_name(integrity_checks(est, uv, X, K, width=W, height=H,
                                  prior_center_km=C, prior_position_sigma_km=3.0,
                                  prior_R=R, prior_attitude_sigma_deg=1.0))
    assert d["residuals_chi2"].value == pytest.approx(
        stats.chi2.sf(float(np.sum((uv - proj) ** 2)), 2 * n - 6), rel=1e-9)
    assert [(c.name, c.threshold) for c in d.values()] == [
        ("inliers", 8), ("spread", 0.05), ("residuals_chi2", 1e-4), ("prior_position", 1e-4),
        ("prior_attitude", 1e-4), ("position_sigma", 5.0), ("conditioning", 1e10)]
    assert d["spread"].note == "convex hull area of the inliers / image area"
    assert d["residuals_chi2"].note.startswith("p-value of chi2=") and \
        d["residuals_chi2"].note.endswith(f"with {2 * n - 6} dof")
    assert d["prior_position"].note.startswith("p-value of Mahalanobis^2=") and \
        d["prior_position"].note.endswith("|d|=0.000 km")
    assert d["prior_attitude"].note.startswith("p-value of (angle/sigma)^2 (3 dof), angle=")
    assert d["position_sigma"].note == "largest position sigma, km"
    assert d["conditioning"].note == "condition number of the column-scaled weighted Jacobian"
    # only one of a prior's two halves given: no prior check
    half = _by_name(integrity_checks(est, uv, X, K, width=W, height=H, prior_center_km=C,
                                     prior_R=R))
    assert "prior_position" not in half and "prior_attitude" not in half
    # three inliers: dof 0, the chi2 test fails with p = 0; the conditioning is computed
    three = PoseEstimate(R=est.R, t=est.t, inliers=np.arange(n) < 3, cov=est.cov, success=True)
    t3 = _by_name(integrity_checks(three, uv, X, K, width=W, height=H))
    assert t3["residuals_chi2"].value == 0.0 and not t3["residuals_chi2"].passed
    assert "nan" in t3["residuals_chi2"].note and np.isfinite(t3["conditioning"].value)
    # a non-finite covariance: the largest sigma is infinite and fails
    bad = PoseEstimate(R=est.R, t=est.t, inliers=est.inliers, cov=np.full((6, 6), np.nan),
                       success=True)
    b = _by_name(integrity_checks(bad, uv, X, K, width=W, height=H))
    assert b["position_sigma"].value == np.inf and not b["position_sigma"].passed
