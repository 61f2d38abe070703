"""Tests of pipeline.identify.frame: one image's identification on a synthetic catalogue."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.catalogue.catalogue import Catalogue
from pipeline.evaluate.synthetic_views import (
    intrinsics,
    perturb_pose,
    random_crater_field,
    synthetic_view,
    view_pose,
)
from pipeline.geometry.selenography import R_MOON_KM, xyz_to_latlon
from pipeline.identify.frame import frame_mode, identify_frame
from pipeline.identify.options import IdentifyOptions, MatchOptions

W = H = 1012
K = intrinsics(672.2, W, H)
#: projected centres: no rim-ellipse offset
OPTS = dataclasses.replace(IdentifyOptions(), match=MatchOptions(rim_centre=False))


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(7)
    xyz, d = random_crater_field(900, -20.0, 145.0, 500.0, d_min_km=4.0, rng=rng)
    lat, lon, h = xyz_to_latlon(xyz)
    cat = Catalogue.from_arrays(lat, lon, d, h_km=h)
    R, C = view_pose(-20.3, 145.4, 110.0, yaw_deg=25.0, tilt_deg=(1.5, -1.0))
    v = synthetic_view(cat.xyz_km, d, R, C, K, width=W, height=H, sigma_px=0.5, n_spurious=4,
                       rng=rng)
    Rp, Cp = perturb_pose(R, C, position_sigma_km=5.0, attitude_sigma_deg=1.0, rng=rng)
    return cat, v, Rp, Cp


def _run(scene, **kw):
    cat, v, Rp, Cp = scene
    args = dict(width=W, height=H, prior_R=Rp, prior_C=Cp, position_sigma_km=5.0,
                attitude_sigma_deg=1.0, mode="tracking", options=OPTS)
    return identify_frame(v.uv, v.diameter_px, cat, K, **{**args, **kw})


def test_tracking_frame_rows_and_residuals(scene):
    """The pairs index the catalogue through ``rows``; the residuals are the detections'
    distances from their craters projected at the pose (an independent projection)."""
    cat, v, _, _ = scene
    fr = _run(scene)
    assert fr and fr.mode == "tracking" and fr.n_catalogue_near == len(fr.rows)
    pairs = fr.result.pairs
    cat_rows = fr.rows[pairs[:, 1]]
    inl = fr.result.inlier
    assert np.mean(v.truth[pairs[inl, 0]] == cat_rows[inl]) >= 0.95 and inl.sum() >= 20
    R, t = fr.result.pose.R, fr.result.pose.t
    Xc = cat.xyz_km[cat_rows] @ R.T + t
    uv = Xc[:, :2] / Xc[:, 2:] @ K[:2, :2].T + K[:2, 2]
    np.testing.assert_allclose(fr.residual_px, np.linalg.norm(v.uv[pairs[:, 0]] - uv, axis=1),
                               atol=1e-9)
    assert np.median(fr.residual_px[inl]) < 1.5  # 0.5 px noise per axis
    out = fr.outcome()
    assert out["status"] == "ok" and out["n_inliers"] == int(inl.sum())


def test_too_few_detections_and_bad_arguments(scene):
    cat, v, Rp, Cp = scene
    fr = identify_frame(v.uv[:5], v.diameter_px[:5], cat, K, width=W, height=H, prior_R=Rp,
                        prior_C=Cp, position_sigma_km=5.0, attitude_sigma_deg=1.0,
                        mode="tracking", options=OPTS)
    assert not fr and fr.result is None and "only 5 craters detected (< 8)" in fr.reason
    assert fr.outcome() == {"status": "no_fix", "reason": fr.reason, "info": {}}
    with pytest.raises(ValueError, match="mode"):
        _run(scene, mode="auto")
    with pytest.raises(ValueError, match="triad index"):
        _run(scene, mode="lost")


def test_min_diameter_narrows_the_search(scene):
    cat, _, _, Cp = scene
    fr = _run(scene, options=dataclasses.replace(OPTS, min_diameter_km=10.0))
    d = np.asarray(cat.column("diameter_km"), float)
    assert np.all(d[fr.rows] >= 10.0) and fr.n_catalogue_near < _run(scene).n_catalogue_near


def test_frame_mode():
    C = np.array([R_MOON_KM + 110.0, 0.0, 0.0])
    kw = dict(width=W, prior_C=C)
    assert frame_mode(OPTS, K, position_sigma_km=5.0, attitude_sigma_deg=1.0, **kw) == "tracking"
    assert frame_mode(OPTS, K, position_sigma_km=100.0, attitude_sigma_deg=180.0, **kw) == "lost"
    lost = dataclasses.replace(OPTS, mode="lost")
    assert frame_mode(lost, K, position_sigma_km=5.0, attitude_sigma_deg=1.0, **kw) == "lost"
