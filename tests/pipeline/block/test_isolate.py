"""pipeline.block.isolate / solve: a frame that does not belong is isolated with its reason
and does not drag the others."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.block.solve import solve_block, subset_ties
from pipeline.block.synthetic import synthetic_strip


@pytest.mark.parametrize("seed,n,k,km", [(21, 5, 2, 8.0), (22, 4, 0, 8.0), (23, 3, 2, 300.0)])
def test_a_foreign_frame_is_isolated_and_the_others_are_unchanged(seed, n, k, km):
    """Frame ``k``'s image lies ``km`` across the track from where its sidecar time puts
    it: 8 km, isolated by the orbit test; 300 km (another image), by the overlap test. The
    others' joint fixes are those of the block without it and hold their covariance."""
    s = synthetic_strip(seed, n_frames=n, foreign=k, foreign_km=km, n_ties=250)
    r = solve_block(s.frames, s.craters, P_single=s.single_cov, ties=s.ties)
    assert [v.index for v in r.isolated] == [k]
    v = r.isolated[0]
    if km < 100:
        assert v.test == "orbit" and v.p_value < 1e-4 and km - 1 < v.distance_km < km + 2
        assert "orbit" in v.reason and "km" in v.reason
    else:
        assert v.test == "overlap" and "no crater and no tie" in v.reason
    rest = [i for i in range(n) if i != k]
    assert r.kept == rest
    alone = solve_block([s.frames[i] for i in rest], s.craters,
                        P_single=s.single_cov[rest], ties=subset_ties(s.ties, rest))
    assert alone.isolated == []
    np.testing.assert_allclose(r.fit.C, alone.fit.C, atol=1e-6)
    np.testing.assert_allclose(r.fit.cov, alone.fit.cov, rtol=1e-6, atol=1e-12)
    for row, i in enumerate(rest):
        e = r.fit.C[row] - s.C_true[i]
        assert np.sqrt(e @ np.linalg.solve(r.fit.position_cov(row), e)) < 5.0


def test_a_clean_strip_keeps_every_frame():
    s = synthetic_strip(24, n_frames=5, n_ties=250)
    r = solve_block(s.frames, s.craters, P_single=s.single_cov, ties=s.ties)
    assert r.isolated == [] and r.kept == list(range(5))
    assert all(p > 1e-4 for p in r.residual_p.values())
    assert 0.3 < r.tie_sigma_px < 0.8  # estimated; the truth is 0.5 px


def test_a_frame_whose_craters_do_not_fit_is_isolated_by_its_residuals():
    """Frame 1's detections carry 8x the noise its sigmas say (a failed identification
    admitted by its own checks would look like this): its crater residuals fail chi2."""
    s = synthetic_strip(25, n_frames=4, n_ties=200)
    rng = np.random.default_rng(0)
    frames = list(s.frames)
    f = frames[1]
    frames[1] = replace(f, uv=f.uv + rng.normal(size=f.uv.shape) * 8 * f.sigma_px[:, None])
    r = solve_block(frames, s.craters, P_single=s.single_cov, ties=None)
    assert 1 in {v.index for v in r.isolated}
    v = [v for v in r.isolated if v.index == 1][0]
    assert v.test in ("residuals", "orbit")
    assert 1 not in r.kept and len(r.kept) == 3


def test_subset_ties_keeps_points_seen_twice():
    s = synthetic_strip(26, n_frames=3, n_ties=150)
    sub = subset_ties(s.ties, [0, 2])
    assert set(sub.frame) <= {0, 1}
    counts = np.bincount(sub.point)
    assert np.all(counts >= 2)
    # every kept observation is one of the originals of frames 0 and 2
    orig = {(int(f), tuple(np.round(u, 9))) for f, u in zip(s.ties.frame, s.ties.uv,
                                                             strict=True)}
    back = {0: 0, 1: 2}
    assert all((back[int(f)], tuple(np.round(u, 9))) in orig
               for f, u in zip(sub.frame, sub.uv, strict=True))
    assert subset_ties(s.ties, [1]) is None


def test_three_frames_off_one_orbit_are_all_left_out():
    """Of three frames, one 8 km off: any two lie on a free-fall arc, so the orbit test
    cannot tell which; no joint fix is claimed (a wrong one would be the worst outcome)."""
    s = synthetic_strip(27, n_frames=3, foreign=2, n_ties=200)
    r = solve_block(s.frames, s.craters, P_single=s.single_cov, ties=s.ties)
    assert r.fit is None and r.kept == []
    assert sorted(v.index for v in r.isolated) == [0, 1, 2]
    assert all("cannot tell" in v.reason for v in r.isolated)
