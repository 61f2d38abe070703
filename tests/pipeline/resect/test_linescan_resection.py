"""Line-scan resection on simulated pushbroom strips with jitter: fixes, accuracy, NEES."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from pipeline.resect.linescan_resection import resect_linescan
from pipeline.simulate.pushbroom import (
    PushbroomScene,
    navigation_camera,
    simulate_strip,
    strip_points,
)

SIGMA_PX, POS_SIGMA_KM, ATT_SIGMA_RAD = 0.3, 0.05, 2e-4
SCENE = PushbroomScene(width=1024, height=4096, jitter_urad=0.5, seed=11)


@pytest.fixture(scope="module")
def truth():
    return simulate_strip(SCENE)


def _trial(truth, seed, *, n=40, blunder_px=0.0):
    nav, pos, att = navigation_camera(SCENE, position_sigma_km=POS_SIGMA_KM,
                                      attitude_sigma_rad=ATT_SIGMA_RAD, seed=seed)
    X, uv = strip_points(truth, n, seed=1000 + seed)
    obs = uv + np.random.default_rng(2000 + seed).normal(0.0, SIGMA_PX, uv.shape)
    obs[0, 0] += blunder_px
    fix = resect_linescan(nav, X, obs, sigma_px=SIGMA_PX, position_sigma_km=POS_SIGMA_KM,
                          attitude_sigma_rad=ATT_SIGMA_RAD)
    return nav, fix, np.r_[pos.ravel(), att.ravel()]


def test_strips_are_fixed_to_a_fraction_of_a_pixel_with_consistent_covariance(truth):
    """12 strips (held-out check points): all fixed, median error << 1.5 GSD, NEES in range."""
    nees, check, before = [], [], []
    for seed in range(12):
        nav, fix, true_params = _trial(truth, seed)
        assert fix, (seed, fix.p_value, fix.converged)
        err = fix.params - true_params
        nees.append(err @ np.linalg.solve(fix.covariance, err))
        Xc, uvc = strip_points(truth, 100, seed=3000 + seed)
        got, ok = fix.camera.ground_to_image(Xc)
        assert ok.all()
        check.append(np.median(np.linalg.norm(got - uvc, axis=1)))
        before.append(np.median(np.linalg.norm(nav.ground_to_image(Xc)[0] - uvc, axis=1)))
    # the navigation was off by tens of pixels; the fix puts check points within 0.3 px
    # (1 px = 1 GSD here: 0.5 m)
    assert min(before) > 20.0
    assert max(check) < 0.3
    # NEES of 12 parameters over 12 strips within the two-sided 99 % band of chi-square(144)
    total = float(np.sum(nees))
    assert stats.chi2.ppf(0.005, 144) < total < stats.chi2.ppf(0.995, 144)


def test_a_blunder_fails_the_integrity_check(truth):
    _, fix, _ = _trial(truth, 0, blunder_px=15.0)
    assert fix.converged and not fix and fix.p_value < 1e-3


def test_bad_input_is_refused(truth):
    with pytest.raises(ValueError):
        resect_linescan(truth, np.zeros((2, 3)), np.zeros((2, 2)), sigma_px=0.3,
                        position_sigma_km=0.05, attitude_sigma_rad=1e-4)
