"""Tests of pipeline.resect.resection: pose, covariance (Monte Carlo), CRLB, pitfalls, integrity."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.evaluate.synthetic_views import (
    intrinsics,
    random_crater_field,
    synthetic_view,
    view_pose,
)
from pipeline.resect.resection import (
    colmap_covariance_to_phi_center,
    crlb_pose,
    estimate_pose,
    estimate_pose_pycolmap,
    hull_fraction,
    integrity_checks,
    project_points,
    reprojection_jacobian,
    rotation_angle_deg,
)

W = H = 1012
K = intrinsics(672.2, W, H)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(1)
    R, C = view_pose(-20.0, 145.0, 110.0, yaw_deg=30.0, tilt_deg=(3.0, -2.0))
    xyz, d = random_crater_field(300, -20.0, 145.0, 110.0, rng=rng)
    v = synthetic_view(xyz, d, R, C, K, width=W, height=H, sigma_px=1.0, p_detect=1.0,
                       n_spurious=0, rng=rng)
    X = xyz[v.truth]
    uv0, _ = project_points(K, R, -R @ C, X)
    return R, C, X, uv0


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="uv must have shape"):
        estimate_pose_pycolmap(np.zeros((5, 3)), np.zeros((5, 3)), K, width=W, height=H)
    with pytest.raises(ValueError, match="same length"):
        estimate_pose_pycolmap(np.zeros((5, 2)), np.zeros((6, 3)), K, width=W, height=H)
    with pytest.raises(ValueError, match="K must be"):
        project_points(np.eye(2), np.eye(3), np.zeros(3), np.zeros((1, 3)))
    assert not estimate_pose_pycolmap(np.zeros((3, 2)), np.zeros((3, 3)), K, width=W, height=H)


def test_jacobian_matches_finite_differences(scene):
    R, C, X, _ = scene
    t = -R @ C
    J = reprojection_jacobian(X[:10], K, R, t)
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        R2 = Rotation.from_rotvec(d[:3]).as_matrix() @ R
        C2 = C + d[3:]
        uv2 = project_points(K, R2, -R2 @ C2, X[:10])[0]
        uv1 = project_points(K, R, t, X[:10])[0]
        np.testing.assert_allclose((uv2 - uv1) / h, J[:, :, k], rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("method", ["pycolmap", "opencv-usac_magsac", "opencv-ransac"])
def test_exact_pose_with_outliers(scene, method):
    R, C, X, uv0 = scene
    rng = np.random.default_rng(5)
    uv = uv0 + rng.normal(0, 0.5, uv0.shape)
    bad = rng.choice(len(uv), len(uv) // 3, replace=False)
    uv[bad] = rng.uniform(0, W, (len(bad), 2))
    est = estimate_pose(uv, X, K, method=method, width=W, height=H, seed=0)
    assert est
    good = np.ones(len(uv), bool)
    good[bad] = False
    assert (est.inliers & ~good).sum() <= 3  # a few random points may fall within 4 px
    assert (est.inliers & good).sum() >= good.sum() - 2
    assert np.linalg.norm(est.center_km - C) < 0.1  # 100 m at 110 km altitude, 0.5 px noise
    assert rotation_angle_deg(est.R, R) < 0.03


def test_gradient_tolerance_pitfall_in_metres(scene):
    """With metres and the world origin, pycolmap's default tolerance stops early."""
    R, C, X, uv0 = scene
    uv = uv0 + np.random.default_rng(3).normal(0, 1.0, uv0.shape)
    kw = dict(width=W, height=H, origin_km=np.zeros(3))
    loose = estimate_pose_pycolmap(uv, X * 1000, K, gradient_tolerance=1.0, **kw)
    tight = estimate_pose_pycolmap(uv, X * 1000, K, gradient_tolerance=1e-10, **kw)
    local = estimate_pose_pycolmap(uv, X, K, width=W, height=H)
    e_loose = np.linalg.norm(loose.center_km / 1000 - C)
    e_tight = np.linalg.norm(tight.center_km / 1000 - C)
    e_local = np.linalg.norm(local.center_km - C)
    assert abs(e_tight - e_local) < 0.005
    # the loose refinement stops away from the minimum (tens of metres; hundreds for some seeds)
    assert np.linalg.norm(loose.center_km - tight.center_km) / 1000 > 0.01, (e_loose, e_tight)
    assert loose.rms_px > tight.rms_px + 1e-4


def test_covariance_monte_carlo(scene):
    """Reported covariances (ours and pycolmap's converted) match the scatter of estimates;
    the rotation block of pycolmap is half-angle quaternion tangent (phi = 2 d)."""
    R, C, X, uv0 = scene
    X, uv0 = X[:60], uv0[:60]
    rng = np.random.default_rng(7)
    sigma = 1.5
    errs, covs, ccovs = [], [], []
    for k in range(150):
        est = estimate_pose_pycolmap(uv0 + rng.normal(0, sigma, uv0.shape), X, K, width=W,
                                     height=H, seed=k, max_error_px=8.0)
        phi = Rotation.from_matrix(est.R @ R.T).as_rotvec()
        errs.append(np.r_[phi, est.center_km - C])
        covs.append(est.cov)
        ccovs.append(est.cov_colmap)
    errs = np.array(errs)
    emp = np.cov(errs.T)
    rep = np.mean(covs, axis=0)
    rep_c = np.mean(ccovs, axis=0)
    crlb = crlb_pose(X, K, R, -R @ C, sigma_px=sigma)
    ratio = np.diag(emp) / np.diag(rep)
    assert np.all((ratio > 0.6) & (ratio < 1.5)), ratio
    ratio_c = np.diag(emp) / np.diag(rep_c)
    assert np.all((ratio_c > 0.6) & (ratio_c < 1.5)), ratio_c  # would be ~4 on rotation unhalved
    np.testing.assert_allclose(np.diag(rep), np.diag(crlb), rtol=0.15)
    nees = np.mean([e[3:] @ np.linalg.solve(c[3:, 3:], e[3:])
                    for e, c in zip(errs, covs, strict=True)])
    assert 2.2 < nees < 3.9


def test_colmap_conversion_is_linearisation():
    """phi = 2 d and C = -R^T t, checked by pushing a small perturbation through."""
    rng = np.random.default_rng(0)
    R = Rotation.random(random_state=1).as_matrix()
    t = rng.normal(0, 100, 3)
    d = rng.normal(0, 1e-6, 3)
    dt = rng.normal(0, 1e-6, 3)
    q = Rotation.from_matrix(R).as_quat()  # x y z w
    dq = np.r_[np.sin(np.linalg.norm(d)) * d / np.linalg.norm(d), np.cos(np.linalg.norm(d))]
    R2 = (Rotation.from_quat(dq) * Rotation.from_quat(q)).as_matrix()
    C1, C2 = -R.T @ t, -R2.T @ (t + dt)
    phi = Rotation.from_matrix(R2 @ R.T).as_rotvec()
    A = colmap_covariance_to_phi_center(np.eye(6), R, t)  # = A A^T; check A via one vector
    # rebuild A from the function with a rank-one covariance
    v = np.r_[d, dt]
    M = colmap_covariance_to_phi_center(np.outer(v, v), R, t)
    np.testing.assert_allclose(M, np.outer(np.r_[phi, C2 - C1], np.r_[phi, C2 - C1]),
                               rtol=1e-4, atol=1e-16)
    assert A.shape == (6, 6)


def test_crlb_scales_with_noise(scene):
    R, C, X, _ = scene
    c1 = crlb_pose(X, K, R, -R @ C, sigma_px=1.0)
    c2 = crlb_pose(X, K, R, -R @ C, sigma_px=2.0)
    np.testing.assert_allclose(c2, 4 * c1, rtol=1e-9)
    c_few = crlb_pose(X[:10], K, R, -R @ C, sigma_px=1.0)
    assert np.trace(c_few[3:, 3:]) > np.trace(c1[3:, 3:])


def test_integrity_checks(scene):
    R, C, X, uv0 = scene
    rng = np.random.default_rng(11)
    uv = uv0 + rng.normal(0, 1.0, uv0.shape)
    est = estimate_pose_pycolmap(uv, X, K, width=W, height=H)
    kw = dict(width=W, height=H, sigma_px=1.0, prior_center_km=C + [3, -2, 1],
              prior_position_sigma_km=5.0, prior_R=R, prior_attitude_sigma_deg=1.0)
    checks = {c.name: c for c in integrity_checks(est, uv, X, K, **kw)}
    assert all(c.passed for c in checks.values()), checks
    # the detection noise is really 1 px: claiming 0.3 px fails the chi2 test
    bad = {c.name: c for c in integrity_checks(est, uv, X, K, **{**kw, "sigma_px": 0.3})}
    assert not bad["residuals_chi2"].passed
    # a prior 60 km away (5 km sigma) disagrees
    far = {c.name: c for c in integrity_checks(est, uv, X, K, **{**kw,
           "prior_center_km": C + [60, 0, 0]})}
    assert not far["prior_position"].passed
    # inliers bunched in one corner fail the spread test
    corner = (uv[:, 0] < 200) & (uv[:, 1] < 200)
    est_c = estimate_pose_pycolmap(uv[corner], X[corner], K, width=W, height=H)
    cc = {c.name: c for c in integrity_checks(est_c, uv[corner], X[corner], K, **kw)}
    assert not cc["spread"].passed
    assert hull_fraction([[0, 0], [W, 0], [W, H], [0, H]], width=W, height=H) == pytest.approx(1)


def test_weighted_refinement_with_catalogue_height_errors():
    """Catalogue heights off by 8 % of D: the weighted ML refinement under the matching noise
    model is more accurate than the unweighted one and its covariance is consistent."""
    from pipeline.resect.resection import point_covariance_px, refine_pose_weighted

    rng = np.random.default_rng(2)
    R, C = view_pose(-20.0, 145.0, 110.0, yaw_deg=30.0, tilt_deg=(15.0, -10.0))
    xyz, d = random_crater_field(300, -20.0, 145.0, 110.0, rng=rng)
    v = synthetic_view(xyz, d, R, C, K, width=W, height=H, sigma_px=1.0, p_detect=1.0,
                       n_spurious=0, rng=rng)
    X, D = xyz[v.truth], d[v.truth]
    up = X / np.linalg.norm(X, axis=1, keepdims=True)
    sh = 0.08 * D
    e_w, e_u, nees = [], [], []
    for _ in range(60):
        Xn = X + up * (rng.normal(0, 1, len(X)) * sh)[:, None]
        uv = project_points(K, R, -R @ C, Xn)[0] + rng.normal(0, 1.0, (len(X), 2))
        est = estimate_pose_pycolmap(uv, X, K, width=W, height=H, max_error_px=50.0)
        cp = point_covariance_px(X, K, est.R, est.t, sigma_px=1.0, sigma_h_km=sh)
        R2, t2, cov, chi2 = refine_pose_weighted(uv, X, K, est.R, est.t, cp)
        err = -R2.T @ t2 - C
        e_w.append(np.linalg.norm(err))
        e_u.append(np.linalg.norm(est.center_km - C))
        nees.append(err @ np.linalg.solve(cov[3:, 3:], err))
    assert np.median(e_w) < 0.85 * np.median(e_u)  # measured 157 m against 245 m
    assert 2.2 < np.mean(nees) < 4.2  # measured 3.2
    with pytest.raises(ValueError):
        refine_pose_weighted(uv, X, K, R, -R @ C, cp[:3])


def test_real_isis_control_network_resection(repo_root):
    """Resection of the 7 Apollo 15 Metric images of the ISIS control network apolloNet
    (real measures, jigsaw-adjusted ground points; data/isis/apollo_network).

    The a priori SPICE cameras reproject the ground points at 39-47 px RMS (a pointing bias,
    docs/isis-import.md); the resection reprojects its inliers (81-97 % of the measures within
    15 px) at 0.4-1.5 px RMS, 0.26 deg from the a priori attitude (measured).
    """
    import csv
    import json

    from pipeline.geometry.camera import Pose, ideal_intrinsics, project_world
    from pipeline.io.isis import geometry_from_isd

    net = repo_root / "data" / "isis" / "apollo_network"
    assert (net / "measures.csv").is_file(), "the project ships data/isis/apollo_network"
    images = json.loads((net / "images.json").read_text())
    rows = list(csv.DictReader(open(net / "measures.csv")))
    n_done = 0
    for isd_name, info in images.items():
        isd = json.loads((net / isd_name).read_text())
        label = {"IsisCube": {"AlphaCube": info["alpha_cube"],
                              "Instrument": {"StartTime": info["start_time"]}}}
        geo = geometry_from_isd(isd, label=label)
        cam, pose = geo.camera(), geo.pose
        mine = [r for r in rows if r["serial"] == info["serial"]]
        uv_raw = np.array([(float(r["sample"]) - 0.5, float(r["line"]) - 0.5) for r in mine])
        X = np.array([(float(r["x_km"]), float(r["y_km"]), float(r["z_km"])) for r in mine])
        if len(X) < 12:
            continue
        Kc = ideal_intrinsics(cam)
        rays = cam.unproject(uv_raw)
        uv = rays[:, :2] / rays[:, 2:] @ Kc[:2, :2].T + Kc[:2, 2]
        est = estimate_pose_pycolmap(uv, X, Kc, width=cam.width, height=cam.height,
                                     max_error_px=15.0)
        assert est, isd_name
        pr = project_world(cam, Pose(est.R, est.t), X)[0]
        rms = np.sqrt(np.mean(np.sum((pr - uv_raw)[est.inliers] ** 2, axis=1)))
        pr0 = project_world(cam, pose, X)[0]
        rms0 = np.sqrt(np.mean(np.sum((pr0 - uv_raw) ** 2, axis=1)))
        assert est.inliers.mean() > 0.75 and rms < 6.0 and rms0 > 5 * rms, (isd_name, rms, rms0)
        assert 0.2 < rotation_angle_deg(est.R, pose.R) < 1.2
        n_done += 1
    assert n_done >= 5


def _view_118km(rng, *, tilt_deg, n):
    """A view from 118 km over the Apollo 15 area: pose, the first ``n`` visible catalogue
    centres of a random crater field (km) and their local vertical unit vectors."""
    R, C = view_pose(-20.0, 145.0, 118.0, yaw_deg=30.0, tilt_deg=tilt_deg)
    xyz, d = random_crater_field(120, -20.0, 145.0, 118.0, rng=rng)
    v = synthetic_view(xyz, d, R, C, K, width=W, height=H, sigma_px=1.0, p_detect=1.0,
                       n_spurious=0, rng=rng)
    X = xyz[v.truth][:n]
    return R, C, X, X / np.linalg.norm(X, axis=1, keepdims=True)


def test_common_bias_nuisance_covers_a_systematic_offset():
    """Detections all shifted by one unknown 2D offset (|b| ~ 8 px) and catalogue centres all
    ~1 km below the detected rim plane (the pattern measured on the real Apollo frames,
    docs/resect.md): the plain weighted fit claims its usual covariance and is wrong by many
    sigma; with the nuisance (bias, height) priors of that size its marginal covariance
    covers the error (NEES near 3), and the nuisance estimate is consistent."""
    from pipeline.resect.resection import (
        bias_check,
        point_covariance_px,
        refine_pose_weighted,
        refine_pose_with_bias,
    )

    rng = np.random.default_rng(7)
    R, C, X, up = _view_118km(rng, tilt_deg=(2.0, -1.0), n=25)
    sb, sh = 8.0, 1.0
    m_plain, m_nuis, b_ok = [], [], []
    for _ in range(40):
        b = rng.normal(0, sb, 2)
        h = rng.normal(0, sh)
        uv = project_points(K, R, -R @ C, X + h * up)[0] + b + rng.normal(0, 1.0, (len(X), 2))
        est = estimate_pose_pycolmap(uv, X, K, width=W, height=H, max_error_px=50.0)
        cp = point_covariance_px(X, K, est.R, est.t, sigma_px=1.0)
        R1, t1, cov1, _ = refine_pose_weighted(uv, X, K, est.R, est.t, cp)
        e1 = -R1.T @ t1 - C
        m_plain.append(e1 @ np.linalg.solve(cov1[3:, 3:], e1))
        R2, t2, q, cov2, chi2 = refine_pose_with_bias(uv, X, K, est.R, est.t, cp,
                                                      bias_sigma_px=sb, height_sigma_km=sh)
        e2 = -R2.T @ t2 - C
        m_nuis.append(e2 @ np.linalg.solve(cov2[3:6, 3:6], e2))
        b_ok.append(bias_check(q[:2], cov2[6:8, 6:8], bias_sigma_px=sb).passed)
        assert chi2 / (2 * len(X) - 6) < 2.0
    assert np.median(m_plain) > 25.0  # the plain covariance is far too small (> 5 sigma)
    assert 1.5 < np.mean(m_nuis) < 4.5  # consistent: expected 3
    assert np.mean(b_ok) > 0.95
    # without the height term: 8 parameters, the h row empty, h stays 0
    q0, cov0 = refine_pose_with_bias(uv, X, K, est.R, est.t, cp, bias_sigma_px=sb)[2:4]
    assert q0[2] == 0.0 and np.all(cov0[8] == 0.0) and np.all(np.isfinite(cov0[:8, :8]))
    with pytest.raises(ValueError):
        refine_pose_with_bias(uv, X, K, R, -R @ C, cp, bias_sigma_px=0.0)


def test_bias_check_refuses_an_offset_beyond_its_prior():
    from pipeline.resect.resection import bias_check

    cov = np.eye(2) * 0.5
    assert bias_check([1.0, -2.0], cov, bias_sigma_px=3.0).passed
    c = bias_check([20.0, 15.0], cov, bias_sigma_px=3.0, alpha=1e-4)
    assert not c.passed and c.name == "bias"


def test_rim_centre_offset_is_the_centre_of_the_projected_rim_ellipse():
    """The image of a rim circle is an ellipse whose centre is not the image of the circle's
    centre; the closed form (pole of the line at infinity) matches an ellipse fitted to the
    projected rim points, and is ~0 for a small crater at the boresight."""
    from skimage.measure import EllipseModel

    from pipeline.resect.resection import rim_centre_offset_px

    R, C = view_pose(-20.0, 145.0, 100.0, yaw_deg=30.0, tilt_deg=(12.0, -8.0))
    t = -R @ C
    rng = np.random.default_rng(3)
    lat = -20.0 + rng.uniform(-1.2, 1.2, 12)
    lon = 145.0 + rng.uniform(-1.2, 1.2, 12)
    from pipeline.geometry.selenography import latlon_to_xyz

    X = latlon_to_xyz(lat, lon, rng.uniform(-2, 2, 12))
    D = rng.uniform(5.0, 90.0, 12)
    off = rim_centre_offset_px(X, D, K, R, t)
    up = X / np.linalg.norm(X, axis=1, keepdims=True)
    for k in range(len(X)):
        e1 = np.cross(up[k], [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(up[k], e1)
        a = np.linspace(0, 2 * np.pi, 90, endpoint=False)
        rim = X[k] + 0.5 * D[k] * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)
        uv_rim = project_points(K, R, t, rim)[0]
        m = EllipseModel.from_estimate(uv_rim)
        assert m
        centre = project_points(K, R, t, X[k:k + 1])[0][0] + off[k]
        np.testing.assert_allclose(m.center, centre, atol=1e-3)
    assert np.max(np.linalg.norm(off, axis=1)) > 2.0  # large craters: pixels, not noise
    # a 2 km crater straight below the camera: no offset
    Xc = C / np.linalg.norm(C) * 1737.4
    small = rim_centre_offset_px(Xc[None], [2.0], K, *view_pose(-20.0, 145.0, 100.0))[0]
    assert np.linalg.norm(small) < 1e-6


def test_height_only_nuisance():
    """bias_sigma_px = 0 with a height prior: only the common height is estimated; the bias
    rows stay zero; both 0 is refused (that is the plain weighted model)."""
    from pipeline.resect.resection import (
        point_covariance_px,
        refine_pose_weighted,
        refine_pose_with_bias,
    )

    rng = np.random.default_rng(11)
    R, C, X, up = _view_118km(rng, tilt_deg=(10.0, -6.0), n=40)
    uv = project_points(K, R, -R @ C, X + 0.8 * up)[0] + rng.normal(0, 0.3, (len(X), 2))
    cp = point_covariance_px(X, K, R, -R @ C, sigma_px=0.3)
    R2, t2, q, cov, _ = refine_pose_with_bias(uv, X, K, R, -R @ C, cp, bias_sigma_px=0.0,
                                              height_sigma_km=2.0)
    assert q[0] == 0.0 and q[1] == 0.0 and np.all(cov[6:8] == 0.0)
    assert abs(q[2] - 0.8) < 4 * np.sqrt(cov[8, 8])
    e = -R2.T @ t2 - C  # the common height trades against the position: covered by the cov
    assert e @ np.linalg.solve(cov[3:6, 3:6], e) < 16.3
    R1, t1, cov1, _ = refine_pose_weighted(uv, X, K, R, -R @ C, cp)
    e1 = -R1.T @ t1 - C  # the plain model does not know the 0.8 km: far beyond its sigma
    assert e1 @ np.linalg.solve(cov1[3:, 3:], e1) > 25.0
    with pytest.raises(ValueError):
        refine_pose_with_bias(uv, X, K, R, -R @ C, cp, bias_sigma_px=0.0, height_sigma_km=0.0)
