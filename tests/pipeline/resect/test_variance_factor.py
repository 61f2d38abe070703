"""The a-posteriori variance factor of the weighted resection: detections 3x noisier than the
noise model says (issue 31: in every other tested scene the factor is about 1, so a resection
that dropped it reported the same covariances).

Oracles written here: the factor is ``chi2 / (2n - 6)`` of the final residuals under the
model's covariances, about 9 for noise 3x the assumed one; the reported covariance is the
model's Cramer-Rao bound times that factor; over many seeds the pose errors have a NEES of
6 (6 dof) under the reported covariance, and of ~54 under the unscaled bound."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.evaluate.synthetic_views import intrinsics, random_crater_field, view_pose
from pipeline.resect.noise import NoiseModel
from pipeline.resect.refine import Observations, ResectOptions, pose_bound, resect
from pipeline.resect.resection import project_points

W = H = 1012
F_PX = 672.2
K = intrinsics(F_PX, W, H)
ASSUMED_PX = 0.5
TRUE_PX = 1.5  # 3x the assumed noise: variance factor ~9
MODEL = NoiseModel(sigma_px=ASSUMED_PX, sigma_rel=0.0, sigma_border_rel=0.0, cat_sigma_km=1e-6,
                   cat_sigma_xy_rel=0.0, cat_sigma_h_floor_km=1e-6, cat_sigma_h_rel=0.0,
                   cat_rim_height_rel=0.0)
#: no snooping or re-admission (they test each point against the 0.5 px model and would
#: trim the 1.5 px noise), RANSAC's threshold wide enough to keep every point
OPTS = ResectOptions(noise=MODEL, rim_centre_correction=False, snoop_alpha=0.0,
                     readmit_rounds=0, reassociate=False, max_error_px=12.0)


def _view(seed, opts=OPTS):
    rng = np.random.default_rng(seed)
    lat, lon = rng.uniform(-50, 50), rng.uniform(-180, 180)
    R, C = view_pose(lat, lon, 110.0, yaw_deg=rng.uniform(0, 360), tilt_deg=(2.0, -1.0))
    xyz, D = random_crater_field(70, lat, lon, 110.0, d_min_km=2.0, d_max_km=20.0, rng=rng)
    t = -R @ C
    uv, z = project_points(K, R, t, xyz)
    seen = np.flatnonzero((z > 0) & np.all((uv > 30) & (uv < W - 30), axis=1))
    det = uv[seen] + rng.normal(0.0, TRUE_PX, (len(seen), 2))
    obs = Observations(det_uv=det, det_uv_raw=det.copy(),
                       det_diameter_px=D[seen] * F_PX / z[seen], cat_xyz_km=xyz,
                       cat_diameter_km=D, cat_ids=np.arange(len(xyz)).astype(str).astype(object),
                       K=K, width=W, height=H)
    res = resect(obs, np.arange(len(seen)), seen, options=opts)
    assert res and res.matches.n_inliers == len(seen)
    err = np.r_[Rotation.from_matrix(res.est.R @ R.T).as_rotvec(), res.est.center_km - C]
    return res, err


def test_the_covariance_is_the_bound_scaled_by_chi2_over_dof():
    res, _ = _view(11)
    n = res.matches.n_inliers
    # chi2 of the final residuals under the model: the squared Mahalanobis distances
    factor = float(np.sum(res.m2[res.matches.inliers])) / (2 * n - 6)
    assert 6.0 < factor < 13.0  # E = 9 for noise 3x the assumed one
    bound = pose_bound(res, K, options=OPTS)
    np.testing.assert_allclose(res.est.cov, bound * factor, rtol=2e-3, atol=1e-14)


@pytest.mark.parametrize("nuisance", [{"bias_sigma_px": 2.0}, {"height_sigma_km": 0.5}])
def test_with_a_nuisance_the_covariances_are_scaled_too(nuisance):
    opts = replace(OPTS, **nuisance)
    res, _ = _view(12, opts)
    bound = pose_bound(res, K, options=opts)
    ratio = np.diag(res.est.cov) / np.diag(bound)
    assert np.all((ratio > 6.0) & (ratio < 13.0)), ratio
    np.testing.assert_allclose(ratio, ratio[0], rtol=2e-3)
    if "bias_sigma_px" in nuisance:
        assert res.bias_cov_px2 is not None


def test_nees_over_many_seeds_is_that_of_six_dof_with_the_factor_and_not_without():
    nees, nees_bound = [], []
    for seed in range(30):
        res, err = _view(100 + seed)
        nees.append(err @ np.linalg.solve(res.est.cov, err))
        bound = pose_bound(res, K, options=OPTS)
        nees_bound.append(err @ np.linalg.solve(bound, err))
    nees, nees_bound = np.array(nees), np.array(nees_bound)
    # mean of 30 chi2(6) draws: 6 +- 0.63 (1 sigma); with a factor estimated from ~80
    # residuals each, a little more
    assert 4.0 < nees.mean() < 8.5, nees.mean()
    # against the model's own bound the errors are 3x too large: NEES ~54
    assert 35.0 < nees_bound.mean() < 80.0, nees_bound.mean()
