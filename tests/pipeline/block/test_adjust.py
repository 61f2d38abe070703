"""pipeline.block.adjust: the joint fit of a block on synthetic strips with known poses and a
known regionally correlated catalogue error."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.block.adjust import (
    GM_MOON_KM3_S2,
    BlockOptions,
    TieSet,
    adjust_block,
    orbit_triples,
    predict_on_orbit,
)
from pipeline.block.synthetic import synthetic_strip


def _nees(fit, s):
    return np.array([(fit.C[i] - s.C_true[i]) @ np.linalg.solve(fit.position_cov(i),
                                                                 fit.C[i] - s.C_true[i])
                     for i in range(len(s.frames))])


@pytest.fixture(scope="module")
def strips():
    """Eight 4-frame strips (seeds 1..8), each with its own regional offset."""
    return [synthetic_strip(seed, n_frames=4, n_ties=250) for seed in range(1, 9)]


def test_joint_covariance_holds_and_the_block_beats_single_frames(strips):
    """NEES per frame (3 dof) in [1, 5], the block closer than each frame alone on
    average, no frame over 5 sigma; the single-frame covariances (no regional part) do not
    hold (their NEES is larger)."""
    nees, nees_single, err, err_single = [], [], [], []
    for s in strips:
        fit = adjust_block(s.frames, s.craters, ties=s.ties)
        assert fit.success and fit.n_shared > 10
        nees += list(_nees(fit, s))
        err += list(np.linalg.norm(fit.C - s.C_true, axis=1))
        for i, f in enumerate(s.frames):
            e = f.C0 - s.C_true[i]
            err_single.append(np.linalg.norm(e))
            nees_single.append(e @ np.linalg.solve(s.single_cov[i], e))
    nees = np.array(nees)
    assert 1.0 <= nees.mean() <= 5.0, nees.mean()
    assert np.all(np.sqrt(nees) < 5.0)
    assert np.mean(err) < np.mean(err_single)
    assert np.mean(nees_single) > nees.mean()


def test_without_the_regional_parameter_the_covariance_is_too_small(strips):
    """The same strips with the regional error treated as independent per crater: the
    sigmas shrink and the NEES grows past what chi2(3) allows for 32 frames."""
    with_reg, without = [], []
    for s in strips[:4]:
        with_reg += list(_nees(adjust_block(s.frames, s.craters, ties=s.ties), s))
        fit = adjust_block(s.frames, s.craters, ties=s.ties,
                           options=BlockOptions(regional_sigma_xy_km=0.0))
        without += list(_nees(fit, s))
    assert np.mean(without) > 2 * np.mean(with_reg)
    assert np.mean(without) > 5.0


def test_sparse_covariance_equals_the_dense_one(strips):
    s = strips[0]
    ties = TieSet(s.ties.X0, s.ties.frame, s.ties.point, s.ties.uv, s.ties.sigma_px,
                  s.ties.sigma_h_km)
    sparse = adjust_block(s.frames, s.craters, ties=ties)
    dense = adjust_block(s.frames, s.craters, ties=ties,
                         options=BlockOptions(covariance="dense"))
    np.testing.assert_allclose(sparse.C, dense.C, atol=1e-9)
    np.testing.assert_allclose(sparse.cov, dense.cov, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(sparse.regional_cov_km2, dense.regional_cov_km2, rtol=1e-6)


def test_frame_jacobian_agrees_with_scipys_numeric_one(strips):
    s = strips[1]
    a = adjust_block(s.frames, s.craters, ties=s.ties)
    b = adjust_block(s.frames, s.craters, ties=s.ties,
                     options=BlockOptions(jacobian="numeric"))
    np.testing.assert_allclose(a.C, b.C, atol=2e-3)        # km: both at the one minimum
    np.testing.assert_allclose(np.sqrt(np.diagonal(a.cov)), np.sqrt(np.diagonal(b.cov)),
                               rtol=1e-3)


def test_one_frame_alone_is_the_single_frame_fit(strips):
    """A frame alone without regional part and orbit reproduces its single-frame estimate
    (the start it was made from)."""
    s = strips[2]
    f = s.frames[0]
    one = adjust_block([f], s.craters, options=BlockOptions(regional_sigma_xy_km=0.0,
                                                            orbit=False, loss="linear"))
    np.testing.assert_allclose(one.C[0], f.C0, atol=1e-4)
    np.testing.assert_allclose(one.position_cov(0), s.single_cov[0], rtol=1e-4)


def test_a_gross_crater_error_is_held_by_the_robust_loss():
    """A detection 40 px off in one frame (of a crater every frame sees) moves that frame
    far less under the Huber loss than under plain least squares."""
    s = synthetic_strip(11, n_frames=3, n_ties=150)
    frames = list(s.frames)
    shared = set(frames[0].crater) & set(frames[1].crater) & set(frames[2].crater)
    j = int(np.flatnonzero(np.isin(frames[1].crater, sorted(shared)))[0])
    uv = frames[1].uv.copy()
    uv[j] += 40.0
    frames[1] = replace(frames[1], uv=uv)
    robust = adjust_block(frames, s.craters, ties=s.ties)
    plain = adjust_block(frames, s.craters, ties=s.ties, options=BlockOptions(loss="linear"))
    clean = adjust_block(s.frames, s.craters, ties=s.ties)
    assert (np.linalg.norm(robust.C[1] - clean.C[1])
            < 0.5 * np.linalg.norm(plain.C[1] - clean.C[1]))


def test_free_fall_prediction_on_a_circular_orbit():
    """Two points of a circular orbit 110 km up predict a third 25 and 50 s away to 0.01 and
    0.05 km (the constant-gravity model's error)."""
    r = 1737.4 + 110.0
    w = np.sqrt(GM_MOON_KM3_S2 / r ** 3)

    def C(t):
        return r * np.array([np.cos(w * t), np.sin(w * t), 0.0])

    p, L = predict_on_orbit(C(0.0), C(25.0), 0.0, 25.0, 50.0)
    assert np.linalg.norm(p - C(50.0)) < 0.05
    np.testing.assert_allclose(L, [-1.0, 2.0])
    p, _ = predict_on_orbit(C(0.0), C(50.0), 0.0, 50.0, 25.0)
    assert np.linalg.norm(p - C(25.0)) < 0.01
    # a straight line (no gravity) would be 0.45 km off at 25 s between points 50 s apart
    assert np.linalg.norm((C(0.0) + C(50.0)) / 2 - C(25.0)) > 0.4


def test_orbit_triples_skip_gaps_and_frames_without_time():
    t = np.array([0.0, 25.0, 50.0, np.nan, 75.0, 400.0, 425.0, 450.0])
    tri = orbit_triples(t, max_gap_s=120.0)
    assert tri.tolist() == [[0, 1, 2], [1, 2, 4], [5, 6, 7]]


def test_shapes_are_checked(strips):
    s = strips[0]
    with pytest.raises(ValueError, match="baselines"):
        adjust_block(s.frames, s.craters, baselines=np.zeros((2, 3)))
    bad = replace(s.frames[0], crater=s.frames[0].crater[:-1])
    with pytest.raises(ValueError, match="must agree"):
        adjust_block([bad], s.craters)
    with pytest.raises(ValueError, match="ties"):
        adjust_block(s.frames, s.craters,
                     ties=replace(s.ties, frame=s.ties.frame + 10))
    with pytest.raises(ValueError, match="at least one frame"):
        adjust_block([], s.craters)
