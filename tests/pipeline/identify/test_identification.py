"""Tests of pipeline.identify (identification, options, triad index) on synthetic fields."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.evaluate.synthetic_views import (
    intrinsics,
    perturb_pose,
    random_crater_field,
    synthetic_view,
    view_pose,
)
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz
from pipeline.identify.identification import (
    choose_mode,
    gate_candidates,
    guided_matching,
    hough_similarity,
    identify_lost,
    identify_tracking,
    image_triads,
    iter_prealignments,
    nadir_ground,
    prealign_similarity,
    predict_catalogue,
    tilt_hypotheses,
)
from pipeline.identify.options import LostOptions, MatchOptions, TrackingOptions
from pipeline.identify.triad_index import (
    IndexParams,
    build_triad_index,
    load_index,
    save_index,
    triad_invariants,
)

W = H = 1012
K = intrinsics(672.2, W, H)
#: matching for these views, whose detections are projected centres: no rim-ellipse offset,
#: one 4 px threshold (no growth with the diameter), 6 matches at least
POINTS = MatchOptions(max_error_px=4.0, match_sigma_rel=0.0, min_inliers=6, rim_centre=False)
#: the lost-in-space query on the nadir model alone, all triads of the 30 largest detections
NADIR30 = LostOptions(n_det_max=30, neighbours=0, ratio_tol=0.02, size_log_tol=0.6,
                      max_tilt_deg=0.0)
#: the stage's query (its defaults) on the nadir model alone
NADIR = LostOptions(max_tilt_deg=0.0)


def _match(**kw) -> MatchOptions:
    """:data:`POINTS` with ``kw`` replaced."""
    import dataclasses

    return dataclasses.replace(POINTS, **kw)


@pytest.fixture(scope="module")
def field():
    rng = np.random.default_rng(10)
    return random_crater_field(1200, -20.0, 145.0, 600.0, d_min_km=4.0, rng=rng)


def _view(field, rng, **kw):
    xyz, d = field
    lat, lon = -20 + rng.uniform(-3, 3), 145 + rng.uniform(-3, 3)
    R, C = view_pose(lat, lon, rng.uniform(80, 150), yaw_deg=rng.uniform(0, 360),
                     tilt_deg=rng.normal(0, 2, 2))
    return synthetic_view(xyz, d, R, C, K, width=W, height=H, rng=rng, **kw)


def _correct(res, v):
    p = res.pairs[res.inlier]
    return np.mean(v.truth[p[:, 0]] == p[:, 1]), len(p)


def test_choose_mode():
    assert choose_mode(5.0, 1.0, altitude_km=110, f_px=672, width=1012) == "tracking"
    assert choose_mode(200.0, 180.0, altitude_km=110, f_px=672, width=1012) == "lost"


def test_gate_candidates_shapes_and_gates():
    det = np.array([[100.0, 100.0], [300.0, 300.0]])
    pred = np.array([[103.0, 100.0], [500.0, 500.0]])
    cov = np.repeat(np.eye(2)[None] * 4.0, 2, axis=0)
    pairs = gate_candidates(det, [10, 10], pred, [10, 10], cov)
    assert pairs.tolist() == [[0, 0]]
    assert len(gate_candidates(det, [10, 10], pred, [40, 10], cov)) == 0  # size gate
    with pytest.raises(ValueError):
        gate_candidates(det, [10, 10], pred, [10, 10], cov[:1])


def test_gate_candidates_equals_a_loop_over_the_predictions():
    """The vectorised gates give the pairs, in the order, of one Mahalanobis and size test
    per prediction (a loop written for the purpose, the reference)."""
    from scipy import stats
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(2)
    det = rng.uniform(0, 500, (400, 2))
    pred = rng.uniform(0, 500, (300, 2))
    d_det, d_pred = rng.uniform(8, 40, 400), rng.uniform(8, 40, 300)
    a = rng.uniform(1, 6, (300, 2, 2))
    cov = a @ np.transpose(a, (0, 2, 1)) + np.eye(2)
    pairs = gate_candidates(det, d_det, pred, d_pred, cov, gate_alpha=1e-3, size_sigma=0.3)
    g2 = stats.chi2.isf(1e-3, 2)
    rad = np.sqrt(g2 * np.linalg.eigvalsh(cov)[:, -1])
    ref = []
    for j, near in enumerate(cKDTree(det).query_ball_point(pred, rad)):
        for i in near:
            dd = det[i] - pred[j]
            if dd @ np.linalg.inv(cov[j]) @ dd <= g2 and \
                    abs(np.log(d_det[i] / d_pred[j])) <= 3.5 * 0.3:
                ref.append((i, j))
    assert len(ref) > 100 and pairs.tolist() == [list(p) for p in ref]


def test_predict_catalogue_hides_far_side(field):
    xyz, d = field
    R, C = view_pose(-20, 145, 100)
    idx, uv, dpx = predict_catalogue(np.r_[xyz, -xyz], np.r_[d, d], K, R, C, width=W, height=H)
    assert np.all(idx < len(xyz)) and len(idx) > 10
    assert np.all((uv >= 0) & (uv <= W))


def test_tracking_many_views(field):
    """Priors 5 km / 1 deg off: every view identified, matches correct."""
    xyz, d = field
    rng = np.random.default_rng(20)
    n_ok = 0
    for k in range(15):
        v = _view(field, rng, sigma_px=1.0, n_spurious=5)
        Rp, Cp = perturb_pose(v.R, v.C, position_sigma_km=5, attitude_sigma_deg=1, rng=rng)
        res = identify_tracking(v.uv, v.diameter_px, xyz, d, K, width=W, height=H,
                                prior_R=Rp, prior_C=Cp, position_sigma_km=5,
                                attitude_sigma_deg=1, match=_match(seed=k))
        if res:
            frac, n = _correct(res, v)
            assert frac >= 0.95 and n >= 8
            assert np.linalg.norm(res.pose.center_km - v.C) < 0.5
            n_ok += 1
    assert n_ok >= 14


def test_guided_matching_gates_size_before_pairing(field):
    """A small detection closer to a crater's prediction than the crater's own detection
    does not take its match (pairing mutual nearest neighbours first and gating the size
    after would drop it); matches stay one-to-one and nearest first."""
    xyz, d = field
    R, C = view_pose(-20, 145, 100)
    idx, uv, dpx = predict_catalogue(xyz, d, K, R, C, width=W, height=H)
    big = np.flatnonzero(dpx > 20)[:6]
    assert len(big) == 6
    det_uv = uv[big] + 1.5                      # the craters, 2.1 px off their predictions
    det_d = dpx[big]
    small_uv = uv[big] + 0.3                    # ... and a 4 px crater next to each, closer
    duv = np.r_[det_uv, small_uv]
    dd = np.r_[det_d, np.full(len(big), 4.0)]
    pairs = guided_matching(duv, dd, xyz, d, K, R, C, width=W, height=H, max_error_px=4.0,
                            size_log_gate=0.5)
    assert sorted(pairs[:, 0].tolist()) == list(range(6))
    assert np.array_equal(np.sort(pairs[:, 1]), np.sort(idx[big]))
    # two detections of the right size at one crater: the nearer one gets it, once
    two = guided_matching(np.r_[uv[big[:1]] + 0.5, uv[big[:1]] + 2.0], np.r_[det_d[:1], det_d[:1]],
                          xyz, d, K, R, C, width=W, height=H, max_error_px=4.0,
                          size_log_gate=0.5)
    assert two.tolist() == [[0, int(idx[big[0]])]]


def test_guided_matching_gate_grows_with_the_diameter(field):
    """Detections 6 px off their predictions: with a gate of ``hypot(4, 0.12 D)`` the large
    craters (D > 60 px, gate > 8 px) are matched and the smaller ones (D < 33 px, gate < 5.7
    px) are not; with one 4 px threshold neither is."""
    xyz, d = field
    R, C = view_pose(-20, 145, 100)
    idx, uv, dpx = predict_catalogue(xyz, d, K, R, C, width=W, height=H)
    big, small = np.flatnonzero(dpx > 60), np.flatnonzero(dpx < 33)
    assert len(big) >= 4 and len(small) >= 8
    sel = np.r_[big, small]
    ang = np.random.default_rng(2).uniform(0, 2 * np.pi, len(sel))
    duv = uv[sel] + 6.0 * np.c_[np.cos(ang), np.sin(ang)]
    kw = dict(width=W, height=H, max_error_px=4.0, size_log_gate=0.5)
    grown = guided_matching(duv, dpx[sel], xyz, d, K, R, C, error_rel=0.12, **kw)
    assert sorted(grown[:, 0].tolist()) == list(range(len(big)))
    assert np.array_equal(np.sort(grown[:, 1]), np.sort(idx[big]))
    assert len(guided_matching(duv, dpx[sel], xyz, d, K, R, C, **kw)) == 0


def test_prealign_returns_distinct_similarities_best_first():
    """Two planted similarities among random candidates: both come back, the one more
    candidates agree with first; a near copy of a returned one is not returned again."""
    rng = np.random.default_rng(5)
    pred = rng.uniform(0, 1000, (200, 2))
    det = rng.uniform(0, 1000, (400, 2))
    cand = [(int(rng.integers(400)), int(rng.integers(200))) for _ in range(600)]  # chance
    for n, (m, c) in ((40, (1.05 * np.exp(0.02j), 30 - 20j)), (25, (0.9, -40 + 15j))):
        for k in rng.choice(200, n, replace=False):
            z = m * (pred[k, 0] + 1j * pred[k, 1]) + c + complex(*rng.normal(0, 2, 2))
            det = np.vstack([det, [z.real, z.imag]])
            cand.append((len(det) - 1, int(k)))
    cand = np.array(cand)
    kw = dict(tol_px=10.0, max_log_scale=0.15, max_rotation_rad=0.1)
    hyps = prealign_similarity(det, pred, cand, n_hypotheses=3, seed=1, **kw)
    assert len(hyps) >= 2
    (k1, m1, _), (k2, m2, _) = hyps[:2]
    assert abs(m1 - 1.05 * np.exp(0.02j)) < 0.02 and k1.sum() >= 40
    assert abs(m2 - 0.9) < 0.02 and k2.sum() >= 25
    assert np.count_nonzero(k1 & k2) <= 0.5 * k2.sum()
    # one hypothesis asked: the best only; nothing to align: every candidate kept
    assert len(prealign_similarity(det, pred, cand, seed=1, **kw)) == 1
    (keep, m, c), = prealign_similarity(det, pred, cand[:2], tol_px=10.0)
    assert keep.all() and m == 1 and c == 0


def test_prealignments_one_at_a_time_are_the_list():
    """``iter_prealignments`` yields ``prealign_similarity``'s list element by element, the
    Hough vote's first (with and without the vote, more asked than exist, too few pairs)."""
    rng = np.random.default_rng(7)
    pred = rng.uniform(0, 1000, (300, 2))
    det = rng.uniform(0, 1000, (500, 2))
    cand = np.c_[rng.integers(0, 500, 3000), rng.integers(0, 300, 3000)]
    for m, c, n in ((1.02 * np.exp(0.01j), 15 - 10j, 60), (0.95, 30 + 5j, 30)):
        k = rng.choice(300, n, replace=False)
        z = m * (pred[k, 0] + 1j * pred[k, 1]) + c
        det = np.vstack([det, np.c_[z.real, z.imag]])
        cand = np.vstack([cand, np.c_[len(det) - n + np.arange(n), k]])
    for kw in (dict(n_hypotheses=4), dict(n_hypotheses=4, hough=False), dict(n_hypotheses=9),
               dict(n_hypotheses=2, max_scored=500)):
        kw.update(tol_px=10.0, max_log_scale=0.1, max_rotation_rad=0.05, seed=3,
                  centre=(500, 500))
        listed = prealign_similarity(det, pred, cand, **kw)
        lazily = list(iter_prealignments(det, pred, cand, **kw))
        assert len(listed) == len(lazily) >= 2
        for (k1, m1, c1), (k2, m2, c2) in zip(listed, lazily, strict=True):
            assert np.array_equal(k1, k2) and m1 == m2 and c1 == c2
    first = next(iter_prealignments(det, pred, cand, n_hypotheses=4, tol_px=10.0,
                                    max_log_scale=0.1, max_rotation_rad=0.05,
                                    centre=(500, 500)))
    keep, m, c, _ = hough_similarity(det, pred, cand, centre=(500, 500), tol_px=10.0,
                                     max_log_scale=0.1, max_rotation_rad=0.05)
    assert np.array_equal(first[0], keep) and first[1] == m and first[2] == c
    (keep, m, c), = iter_prealignments(det, pred, cand[:2], n_hypotheses=4)
    assert keep.all() and m == 1 and c == 0


def test_hough_vote_finds_the_similarity_when_one_percent_of_candidates_are_true():
    """200 true pairs under a known similarity among 20,000 chance candidates (1 %, the
    dense frames of the benchmark): the vote recovers the similarity and every true pair;
    the 2-point RANSAC alone, at its 20,000 samples, returns a chance pattern first."""
    rng = np.random.default_rng(3)
    m_true, c_true = 1.03 * np.exp(0.012j), 25.0 - 40.0j
    pred = rng.uniform(0, 1012, (1500, 2))
    k_true = rng.choice(1500, 200, replace=False)
    z = m_true * (pred[k_true, 0] + 1j * pred[k_true, 1]) + c_true + (
        rng.normal(0, 3, 200) + 1j * rng.normal(0, 3, 200))
    det = np.vstack([np.c_[z.real, z.imag], rng.uniform(0, 1012, (300, 2))])
    chance = np.c_[rng.integers(0, len(det), 20000), rng.integers(0, 1500, 20000)]
    cand = np.vstack([np.c_[np.arange(200), k_true], chance])
    true = np.zeros(len(cand), bool)
    true[:200] = True
    kw = dict(tol_px=20.0, max_log_scale=0.1, max_rotation_rad=0.08)
    keep, m, c, votes = hough_similarity(det, pred, cand, centre=(506, 506), **kw)
    assert abs(m - m_true) < 0.003 and abs(c - c_true) < 3.0
    assert np.count_nonzero(keep & true) == 200 and votes >= 150
    (k1, m1, _), *_ = prealign_similarity(det, pred, cand, hough=False, n_hypotheses=3,
                                          seed=0, **kw)
    assert abs(m1 - m_true) > 0.01 and np.count_nonzero(k1 & true) < 100
    (k2, m2, _), *_ = prealign_similarity(det, pred, cand, n_hypotheses=3, seed=0,
                                          centre=(506, 506), **kw)
    assert abs(m2 - m_true) < 0.003 and np.count_nonzero(k2 & true) == 200


def test_similarity_searches_check_their_inputs():
    det, pred = np.zeros((4, 2)), np.zeros((5, 2))
    with pytest.raises(ValueError, match="det_uv"):
        hough_similarity(np.zeros((4, 3)), pred, [[0, 0]], centre=(0, 0))
    with pytest.raises(ValueError, match="cand"):
        prealign_similarity(det, pred, [[0, 5], [1, 1], [2, 2]])
    with pytest.raises(ValueError, match="cand"):  # at the call, not at the first element
        iter_prealignments(det, pred, [[0, 5], [1, 1], [2, 2]])
    with pytest.raises(ValueError, match="cand"):
        hough_similarity(det, pred, [[4, 0], [1, 1], [2, 2]], centre=(0, 0))


def test_tracking_identifies_a_dense_frame(repo_root):
    """Views over the D >= 1 km Wang tile of the shipped catalogue (37.5N 120.9E, 119 km,
    150-280 craters seen among 8,000-27,000 candidates, about 1 % true), prior 5 km / 1
    deg: both are identified. Three sampled pre-alignments alone, the first that gave a pose
    taken, put these two 21 and 29 km off (33 and 44 inliers, 66 % and 0 % correct): none of
    them was the true one."""
    from pipeline.catalogue.catalogue import load_catalogue

    cat = load_catalogue(repo_root / "data" / "catalogue" / "unified.parquet")
    d_all = np.asarray(cat.column("diameter_km"), float)
    for seed in (0, 4):
        rng = np.random.default_rng(seed)
        R, C = view_pose(37.5, 120.9, 119.0, yaw_deg=rng.uniform(0, 360),
                         tilt_deg=rng.normal(0, 2, 2))
        up = C / np.linalg.norm(C)
        near = np.flatnonzero(cat.xyz_km @ up >= R_MOON_KM * np.cos(400 / R_MOON_KM))
        xyz, d = cat.xyz_km[near], d_all[near]
        v = synthetic_view(xyz, d, R, C, K, width=W, height=H, sigma_px=1.0, p_detect=0.85,
                           n_spurious=5, rng=rng)
        Rp, Cp = perturb_pose(R, C, position_sigma_km=5.0, attitude_sigma_deg=1.0, rng=rng)
        res = identify_tracking(v.uv, v.diameter_px, xyz, d, K, width=W, height=H,
                                prior_R=Rp, prior_C=Cp, position_sigma_km=5.0,
                                attitude_sigma_deg=1.0,
                                match=_match(match_sigma_rel=0.03, min_inliers=8, seed=seed))
        frac, n = _correct(res, v)
        assert res.info["n_candidates"] > 50 * np.count_nonzero(v.truth >= 0)
        assert frac >= 0.99 and n >= 150, (seed, frac, n)
        assert np.linalg.norm(res.pose.center_km - C) < 0.5
        # the vote's pose explains most of its detections: the sampled pre-alignments
        # are not searched, and searching them changes nothing
        assert res.info["n_prealign_hypotheses"] == 1
        every = identify_tracking(v.uv, v.diameter_px, xyz, d, K, width=W, height=H,
                                  prior_R=Rp, prior_C=Cp, position_sigma_km=5.0,
                                  attitude_sigma_deg=1.0,
                                  options=TrackingOptions(sure_fraction=np.inf),
                                  match=_match(match_sigma_rel=0.03, min_inliers=8, seed=seed))
        assert every.info["n_prealign_hypotheses"] > 1
        assert np.array_equal(every.pairs, res.pairs)
        np.testing.assert_array_equal(every.pose.R, res.pose.R)


def test_tracking_fails_cleanly_without_craters(field):
    xyz, d = field
    R, C = view_pose(-20, 145, 100)
    res = identify_tracking(np.zeros((0, 2)), np.zeros(0), xyz, d, K, width=W, height=H,
                            prior_R=R, prior_C=C, position_sigma_km=5, attitude_sigma_deg=1)
    assert not res and res.reason


def test_triad_invariants_similarity_invariant():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 100, (50, 3, 2))
    ang = 0.7
    Rm = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    q = 3.0 * p @ Rm.T + 17.0
    o1, r1, s1, _ = triad_invariants(p)
    o2, r2, s2, _ = triad_invariants(q[:, [2, 0, 1]])
    np.testing.assert_allclose(r1, r2, rtol=1e-9)
    np.testing.assert_array_equal(s1, s2)
    _, _, s3, _ = triad_invariants(p * [1, -1])  # a mirror flips the orientation
    np.testing.assert_array_equal(s3, -s1)
    with pytest.raises(ValueError):
        triad_invariants(np.zeros((3, 2)))


def test_index_triangles_are_every_closed_triad_in_order():
    """The index's triads of a random pair graph: exactly those a triple loop finds (all three
    pairs present, i < j < k), in the loop's lexicographic order."""
    import itertools

    from pipeline.identify.triad_index import closed_triangles

    rng = np.random.default_rng(3)
    n = 60
    pairs = np.unique(np.sort(rng.integers(0, n, (400, 2)), axis=1), axis=0)
    pairs = pairs[pairs[:, 0] < pairs[:, 1]]
    have = {tuple(p) for p in pairs.tolist()}
    loop = [t for t in itertools.combinations(range(n), 3)
            if {(t[0], t[1]), (t[0], t[2]), (t[1], t[2])} <= have]
    tri = closed_triangles(pairs, n)
    assert len(loop) > 20
    np.testing.assert_array_equal(tri, np.array(loop).reshape(-1, 3))
    assert closed_triangles(pairs[:1], n).shape == (0, 3)


def test_index_roundtrip_and_version(field, tmp_path):
    xyz, d = field
    idx = build_triad_index(xyz, d, [f"c{i}" for i in range(len(xyz))],
                            params=IndexParams(), catalogue_digest="abc")
    assert len(idx) > 1000 and np.all(np.diff(idx.key) >= 0)
    save_index(idx, tmp_path / "i.npz")
    back = load_index(tmp_path / "i.npz")
    np.testing.assert_array_equal(back.tri, idx.tri)
    assert back.meta["catalogue_digest"] == "abc" and back.params == idx.params
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(InputError):
        load_index(tmp_path / "bad.npz")


def test_index_parameters_and_catalogues_that_make_no_triads_are_refused(field):
    xyz, d = field
    for bad, message in (({"d_min_km": 10.0, "d_max_km": 5.0}, "d_min_km <= d_max_km"),
                         ({"side_max_km": -5.0}, "side_max_km > 0"),
                         ({"side_min_km": 80.0}, "side_min_km <= side_max_km"),
                         ({"max_neighbours": 1}, "max_neighbours must be >= 2"),
                         ({"bin_width": 0.0}, "bin_width must be > 0")):
        with pytest.raises(ValueError, match=message):
            IndexParams(**bad)
    with pytest.raises(ValueError, match="a triad needs 3"):
        build_triad_index(xyz, d, params=IndexParams(d_min_km=1e4, d_max_km=1e5))
    small = latlon_to_xyz(np.array([0.0, 0.1, 0.05]), np.array([0.0, 0.0, 0.12]))  # 3-4 km sides
    with pytest.raises(ValueError, match="no triad of 3 craters has a longest side of 10-70 km"):
        build_triad_index(small, np.full(3, 5.0), params=IndexParams())


def test_lost_in_space(field):
    """Prior 100 km off (sigma 100 km), attitude unknown: identified, correct, fast enough."""
    xyz, d = field
    idx = build_triad_index(xyz, d)
    rng = np.random.default_rng(30)
    n_ok = 0
    for k in range(8):
        v = _view(field, rng, sigma_px=1.0, n_spurious=5)
        Cp = v.C + rng.normal(0, 100, 3)
        res = identify_lost(v.uv, v.diameter_px, xyz, d, K, idx, width=W, height=H,
                            prior_C=Cp, position_sigma_km=100, options=NADIR30,
                            match=_match(seed=k))
        if res:
            frac, n = _correct(res, v)
            assert frac >= 0.95 and n >= 8, (frac, n, res.info)
            n_ok += 1
    assert n_ok >= 6


def test_real_catalogue_apollo15_area(repo_root):
    """Views of the project's unified catalogue around the Apollo 15 frames (-20N 145E):
    tracking from 10 km / 1 deg priors and lost-in-space from 100 km priors."""
    from pipeline.catalogue.catalogue import load_catalogue

    path = repo_root / "data" / "catalogue" / "unified.parquet"
    assert path.is_file(), "the project ships data/catalogue/unified.parquet"
    cat = load_catalogue(path)
    up = view_pose(-20.5, 145.0, 0.0)[1]
    near = np.flatnonzero(cat.xyz_km @ (up / np.linalg.norm(up)) >= R_MOON_KM * np.cos(0.35))
    xyz = cat.xyz_km[near]
    d = np.asarray(cat.column("diameter_km"), float)[near]
    idx = build_triad_index(xyz, d)
    rng = np.random.default_rng(40)
    n_track = n_lost = 0
    for k in range(4):
        R, C = view_pose(-20.5 + rng.uniform(-2, 2), 145.0 + rng.uniform(-2, 2),
                         rng.uniform(100, 130), yaw_deg=rng.uniform(0, 360),
                         tilt_deg=rng.normal(0, 1, 2))
        v = synthetic_view(xyz, d, R, C, K, width=W, height=H, sigma_px=1.0, rng=rng)
        Rp, Cp = perturb_pose(R, C, position_sigma_km=10, attitude_sigma_deg=1, rng=rng)
        res = identify_tracking(v.uv, v.diameter_px, xyz, d, K, width=W, height=H,
                                prior_R=Rp, prior_C=Cp, position_sigma_km=10,
                                attitude_sigma_deg=1, match=_match(seed=k, min_inliers=8))
        if res and _correct(res, v)[0] >= 0.95:
            n_track += 1
        lost = identify_lost(v.uv, v.diameter_px, xyz, d, K, idx, width=W, height=H,
                             prior_C=C + rng.normal(0, 100, 3), position_sigma_km=100,
                             options=NADIR30, match=_match(seed=k, min_inliers=8))
        if lost and _correct(lost, v)[0] >= 0.95:
            n_lost += 1
    assert n_track == 4 and n_lost >= 3


def test_build_index_command(field, tmp_path):
    import pyarrow.parquet as pq

    from pipeline.catalogue.catalogue import Catalogue
    from pipeline.cli.main import main as cli_main
    from pipeline.geometry.selenography import xyz_to_latlon

    xyz, d = field
    lat, lon, h = xyz_to_latlon(xyz)
    pq.write_table(Catalogue.from_arrays(lat, lon, d, h_km=h).table, tmp_path / "c.parquet")
    out = tmp_path / "idx.npz"
    assert cli_main(["catalogue", "build-index", "--catalogue", str(tmp_path / "c.parquet"),
                     "--out", str(out)]) == 0
    index = load_index(out)
    assert len(index) > 1000 and len(index.ids) == len(xyz)
    assert index.meta["catalogue_digest"]
    assert cli_main(["catalogue", "build-index", "--catalogue", str(tmp_path / "c.parquet"),
                     "--out", str(tmp_path / "idx.bin")]) == 2


def test_hypothesis_support_against_chance():
    """A dense field (400 craters detected): at the true pose nearly every detection is
    supported, far above the Poisson chance level; at wrong poses (20 km off, 5 deg of yaw)
    the support stays within 5 sigma of chance, which the lost mode requires it to exceed."""
    from scipy.spatial.transform import Rotation

    from pipeline.identify.identification import hypothesis_support

    rng = np.random.default_rng(12)
    xyz, d = random_crater_field(9000, -20.0, 145.0, 400.0, d_min_km=3.0, d_max_km=30.0,
                                 rng=rng)
    R, C = view_pose(-20.0, 145.0, 150.0, yaw_deg=10.0)
    v = synthetic_view(xyz, d, R, C, K, width=W, height=H, sigma_px=1.0, n_spurious=20,
                       min_diameter_px=6.0, rng=rng)
    assert len(v.uv) > 300
    kw = dict(width=W, height=H, verify_px=6.0, size_log_gate=0.7)
    s0, lam0, _ = hypothesis_support(v.uv, v.diameter_px, xyz, d, K, R, -R @ C, **kw)
    assert s0 > 0.8 * np.count_nonzero(v.truth >= 0) and s0 > lam0 + 5 * np.sqrt(lam0)
    for dC, yaw in (([20.0, 0.0, 0.0], 0.0), ([0.0, 0.0, 0.0], 5.0), ([0.0, -15.0, 10.0], 3.0)):
        Rw = Rotation.from_rotvec(np.radians([0.0, 0.0, yaw])).as_matrix() @ R
        Cw = C + np.asarray(dC)
        s1, lam1, n_vis = hypothesis_support(v.uv, v.diameter_px, xyz, d, K, Rw, -Rw @ Cw,
                                             **kw)
        assert n_vis > 300 and lam1 > 10  # dense: many chance coincidences expected
        assert s1 > 8  # more than min_inliers by chance alone: support alone is no proof
        assert s1 < lam1 + 5 * np.sqrt(lam1), (s1, lam1)


def test_lost_in_space_two_passes(field):
    """``n_det_first``: a first pass on the largest detections, the full one only when it
    fails; either way the identification is the right one and says which pass made it."""
    import dataclasses

    xyz, d = field
    idx = build_triad_index(xyz, d)
    rng = np.random.default_rng(33)
    passes = []
    for k in range(4):
        v = _view(field, rng, sigma_px=1.0, n_spurious=5)
        res = identify_lost(v.uv, v.diameter_px, xyz, d, K, idx, width=W, height=H,
                            prior_C=v.C + rng.normal(0, 100, 3), position_sigma_km=100,
                            options=dataclasses.replace(NADIR30, n_det_first=12),
                            match=_match(seed=k))
        if res:
            frac, n = _correct(res, v)
            assert frac >= 0.95 and n >= 8
        passes.append(res.info.get("n_det_pass"))
    assert set(passes) <= {12, 30} and 12 in passes


def test_image_triads_local_neighbours():
    """With ``neighbours`` k, each triad joins a detection with two of its k nearest among
    the largest; NaN positions never take part (the next largest replace them); k = 0 gives
    all triads."""
    rng = np.random.default_rng(4)
    xy = rng.uniform(0, 1000, (60, 2))
    d = rng.uniform(5, 50, 60)
    xy[np.argmax(d)] = np.nan  # the largest: a ray off the sphere
    top = np.argsort(-d)[1:42]  # the 41 largest with a position
    tri = image_triads(xy, d, 41, neighbours=6)
    assert np.isin(tri, top).all() and len(np.unique(np.sort(tri, axis=1), axis=0)) == len(tri)
    assert len(tri) <= 41 * 15
    from scipy.spatial import cKDTree

    _, nb = cKDTree(xy[top]).query(xy[top], 7)
    near = {top[i]: set(top[nb[i, 1:]]) for i in range(len(top))}
    assert all(any({b, c} <= near[a] for a, b, c in (t, t[[1, 2, 0]], t[[2, 0, 1]]))
               for t in tri)
    assert len(image_triads(xy, d, 41, neighbours=0)) == 41 * 40 * 39 // 6


def test_tilt_hypotheses_cover_the_cone():
    """Every tilt up to the largest ring lies within 0.7 step of a hypothesis, nadir first."""
    hyp = tilt_hypotheses(18.0, 6.0)
    assert hyp[0] == (0.0, 0.0) and max(t for t, _ in hyp) == 18.0
    assert tilt_hypotheses(0.0, 6.0) == [(0.0, 0.0)]

    def axis(t, a):
        t, a = np.radians(t), np.radians(a)
        return np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])

    H_ = np.array([axis(t, a) for t, a in hyp])
    rng = np.random.default_rng(0)
    for t, a in zip(rng.uniform(0, 18, 500), rng.uniform(0, 360, 500), strict=True):
        gap = np.degrees(np.arccos(np.clip(H_ @ axis(t, a), -1, 1))).min()
        assert gap <= 0.7 * 6.0, (t, a, gap)


def test_nadir_ground_tilted_camera():
    """A camera tilted by 15 deg towards the image's +v direction: the boresight meets the
    ground south of the sub-camera point (image down = south) at about alt tan(15 deg)."""
    K_ = intrinsics(500.0, 101, 101)
    g0, _ = nadir_ground([[50.5, 50.5]], K_, 100.0)
    g, _ = nadir_ground([[50.5, 50.5]], K_, 100.0, tilt_deg=15.0, tilt_azimuth_deg=90.0)
    assert np.allclose(g0[0], [R_MOON_KM, 0, 0])
    east, north = g[0, 1], g[0, 2]
    assert abs(east) < 1e-9 and -north == pytest.approx(100 * np.tan(np.radians(15)), rel=0.02)
    g, _ = nadir_ground([[50.5, 50.5]], K_, 100.0, tilt_deg=15.0, tilt_azimuth_deg=0.0)
    assert g[0, 1] == pytest.approx(100 * np.tan(np.radians(15)), rel=0.02)  # right = east


def test_lost_in_space_tilted_views(field):
    """Views tilted 14-16 deg: the nadir model's triads are off by more than the ratio
    tolerance; the tilt search identifies them, correctly, and says which tilt did."""
    xyz, d = field
    idx = build_triad_index(xyz, d)
    rng = np.random.default_rng(41)
    n_nadir = n_tilt = 0
    for k in range(5):
        lat, lon = -20 + rng.uniform(-3, 3), 145 + rng.uniform(-3, 3)
        a = rng.uniform(0, 2 * np.pi)
        tilt = rng.uniform(14, 16) * np.array([np.cos(a), np.sin(a)])
        R, C = view_pose(lat, lon, 300.0, yaw_deg=rng.uniform(0, 360), tilt_deg=tilt)
        v = synthetic_view(xyz, d, R, C, K, width=W, height=H, rng=rng, sigma_px=0.5,
                           n_spurious=5)
        kw = dict(width=W, height=H, prior_C=C + rng.normal(0, 100, 3), position_sigma_km=100,
                  match=_match(seed=k))
        n_nadir += bool(identify_lost(v.uv, v.diameter_px, xyz, d, K, idx, options=NADIR, **kw))
        res = identify_lost(v.uv, v.diameter_px, xyz, d, K, idx,
                            options=LostOptions(max_tilt_deg=18.0, tilt_step_deg=6.0), **kw)
        if res:
            frac, n = _correct(res, v)
            assert frac >= 0.95 and n >= 8
            assert res.info["tilt_deg"] >= 6.0 or res.info["n_passes_tried"] == 1
            n_tilt += 1
    assert n_tilt >= 4 and n_tilt > n_nadir, (n_tilt, n_nadir)


def test_inlier_threshold_must_follow_the_noise(field):
    """2 px noise: a 4 px threshold (2 sigma) truncates the residuals, so the estimated noise
    and the covariance come out too small (NEES far above 3); at 4 sigma (8 px) they do not."""
    xyz, d = field
    nees = {4.0: [], 8.0: []}
    for thr in nees:
        rng = np.random.default_rng(21)
        for k in range(40):
            v = _view(field, rng, sigma_px=2.0, n_spurious=5)
            Rp, Cp = perturb_pose(v.R, v.C, position_sigma_km=5, attitude_sigma_deg=1, rng=rng)
            res = identify_tracking(v.uv, v.diameter_px, xyz, d, K, width=W, height=H,
                                    prior_R=Rp, prior_C=Cp, position_sigma_km=5,
                                    attitude_sigma_deg=1,
                                    match=_match(gate_sigma_px=2.0, max_error_px=thr, seed=k))
            if res:
                e = res.pose.center_km - v.C
                nees[thr].append(e @ np.linalg.solve(res.pose.cov[3:, 3:], e))
    med = {t: float(np.median(n)) for t, n in nees.items()}
    assert len(nees[8.0]) >= 36 and len(nees[4.0]) >= 36
    # (the median of a chi2 of 3 dof is 2.37)
    assert med[8.0] < 3.6 and med[4.0] > 4.5 and med[4.0] > 1.4 * med[8.0], med


def test_lost_tilt_search_failing_reports_the_nadir_pass(field):
    """Random detections (no crater pattern): with the stage's settings no pass of the tilt
    search identifies anything, and the result is the nadir pass's, with the number of
    passes tried. (With 6 inliers and ratio tolerance 0.02, the 39 passes identified 19 of
    20 such views: docs/identify.md.)"""
    xyz, d = field
    idx = build_triad_index(xyz, d)
    for s in range(3):
        rng = np.random.default_rng(1000 + s)
        v = _view(field, rng, sigma_px=1.0, n_spurious=0)
        uv = rng.uniform(0, W, (100, 2))
        res = identify_lost(uv, np.exp(rng.uniform(np.log(8), np.log(80), 100)), xyz, d, K,
                            idx, width=W, height=H, prior_C=v.C, position_sigma_km=100,
                            options=LostOptions(max_tilt_deg=12.0, tilt_step_deg=6.0),
                            match=_match(min_inliers=8))
        assert not res and res.reason
        assert res.info["tilt_deg"] == 0.0
        assert res.info["n_passes_tried"] == len(tilt_hypotheses(12.0, 6.0))


def test_triad_hits_and_nadir_votes_of_a_known_nadir_view(field):
    """A nadir view from a known altitude, exact centres: the triads of true detections are
    found in the index with their own catalogue triads, vertex by vertex, and such hits put
    the sub-camera point a few km from the truth, most within the vote's 15 km (the
    tangent planes of the small triads flatten the sphere), all near the prior."""
    from pipeline.identify.identification import nadir_votes, triad_hits

    xyz, d = field
    idx = build_triad_index(xyz, d)
    R, C = view_pose(-20.0, 145.0, 100.0, yaw_deg=30.0)
    v = synthetic_view(xyz, d, R, C, K, width=W, height=H, sigma_px=0.0, p_detect=1.0,
                       n_spurious=5, diameter_sigma=0.02, rng=np.random.default_rng(5))
    alt = float(np.linalg.norm(C) - R_MOON_KM)
    hits = triad_hits(v.uv, v.diameter_px, K, idx, d, alt_km=alt, scale_range=(0.95, 1.05),
                      region=np.ones(len(idx), bool), n_det=30, options=NADIR30)
    assert not hits.reason and hits.n_image_triads == len(hits.tri_d) > 100
    truth = v.truth[hits.tri_d[hits.q]]
    true_hit = np.all(truth == idx.tri[hits.e], axis=1)
    assert true_hit.sum() >= 10
    up = C / np.linalg.norm(C)
    near, feat = nadir_votes(hits, idx, xyz, up=up, position_sigma_km=1.0, nadir_tol_km=15.0)
    assert feat.shape == (len(hits.q), 6)
    err = np.linalg.norm(feat[true_hit, :3] - up * R_MOON_KM, axis=1)
    assert np.median(err) < 3.0 and np.mean(err < 15.0) >= 0.9 and near[true_hit].mean() > 0.95
    # near: within 3 sigma + nadir_tol_km of the prior's sub-camera point
    dist = np.linalg.norm(feat[:, :3] - up * R_MOON_KM, axis=1)
    assert np.array_equal(near, dist <= 3 * 1.0 + 15.0) and not near.all()
    # the scale of a true hit's similarity: the assumed ground is the true one (100 log 1)
    assert np.median(np.abs(feat[true_hit, 3])) < 2.0
    # the detections of the assumed camera lie on the sphere of the given radius
    g = hits.ground_km[np.all(np.isfinite(hits.ground_km), axis=1)]
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), R_MOON_KM, rtol=1e-12)


def test_nadir_ground_follows_the_radius():
    """The ground of the nadir model lies on the sphere of ``radius_km``, the boresight's
    point at ``radius_km`` on the x axis, ``alt_km`` below the camera."""
    K_ = intrinsics(500.0, 101, 101)
    uv = np.array([[50.5, 50.5], [0.0, 0.0], [101.0, 30.0]])
    for r in (R_MOON_KM, 1000.0):
        g, s = nadir_ground(uv, K_, 80.0, radius_km=r)
        np.testing.assert_allclose(np.linalg.norm(g, axis=1), r, rtol=1e-12)
        np.testing.assert_allclose(g[0], [r, 0.0, 0.0], atol=1e-9)
        assert s[0] == pytest.approx(80.0)


def test_tracking_honours_the_radius(field):
    """The same view on a Moon scaled by 1.5 (catalogue, camera and altitude alike) is
    identified with ``radius_km`` scaled too: the prior's altitude, hence its predicted
    shift and margin, come from the radius given."""
    xyz, d = field
    rng = np.random.default_rng(22)
    v = _view(field, rng, sigma_px=0.5, n_spurious=5)
    Rp, Cp = perturb_pose(v.R, v.C, position_sigma_km=3, attitude_sigma_deg=0.5, rng=rng)
    kw = dict(width=W, height=H, prior_R=Rp, attitude_sigma_deg=0.5, match=_match())
    base = identify_tracking(v.uv, v.diameter_px, xyz, d, K, prior_C=Cp,
                             position_sigma_km=3, **kw)
    big = identify_tracking(v.uv, v.diameter_px, 1.5 * xyz, 1.5 * d, K, prior_C=1.5 * Cp,
                            position_sigma_km=4.5, radius_km=1.5 * R_MOON_KM, **kw)
    assert base and big
    assert base.info["prior_shift_px"] == pytest.approx(big.info["prior_shift_px"], rel=1e-9)
    assert np.array_equal(base.pairs, big.pairs)
    # the default radius on the big Moon sees a camera 870 km higher: a far smaller shift
    wrong = identify_tracking(v.uv, v.diameter_px, 1.5 * xyz, 1.5 * d, K, prior_C=1.5 * Cp,
                              position_sigma_km=4.5, **kw)
    assert wrong.info["prior_shift_px"] < 0.5 * big.info["prior_shift_px"]


def test_options_defaults_written_once():
    """The functions' defaults are the options classes' (what the stage's config builds):
    calling without options equals calling with the default objects."""
    import inspect

    for fn in (identify_tracking, identify_lost):
        sig = inspect.signature(fn)
        assert sig.parameters["options"].default is None
        assert sig.parameters["match"].default is None
        assert sig.parameters["radius_km"].default == R_MOON_KM
    assert MatchOptions().inlier_px == 4.0 * MatchOptions().gate_sigma_px
    assert MatchOptions(max_error_px=5.0).inlier_px == 5.0
    m = MatchOptions(gate_sigma_px=2.0, match_sigma_rel=0.05)
    assert m.gate_rel == pytest.approx(4.0 * 0.05)


def test_guided_gate_is_the_noise_model_scaled(field):
    """Guided matching's gate is the shared noise model
    (:func:`pipeline.resect.noise.sigma_model`) scaled to the threshold: a detection at
    0.98 of ``inlier_px / gate_sigma_px * sigma_model(D)`` from its crater is matched, one
    at 1.02 is not."""
    from pipeline.resect.noise import sigma_model

    xyz, d = field
    R, C = view_pose(-20, 145, 100)
    idx, uv, dpx = predict_catalogue(xyz, d, K, R, C, width=W, height=H)
    big = np.flatnonzero(dpx > 40)[:5]
    assert len(big) == 5
    m = MatchOptions(gate_sigma_px=1.0, match_sigma_rel=0.03, rim_centre=False)
    gate = m.inlier_px / m.gate_sigma_px * sigma_model(dpx[big], sigma_px=m.gate_sigma_px,
                                                       sigma_rel=m.match_sigma_rel)
    assert np.all(gate > 1.2 * m.inlier_px)  # the growth with D matters here
    kw = dict(width=W, height=H, max_error_px=m.inlier_px, size_log_gate=0.5,
              error_rel=m.gate_rel)
    for f, n in ((0.98, 5), (1.02, 0)):
        det = uv[big] + np.c_[f * gate, np.zeros(5)]
        pairs = guided_matching(det, dpx[big], xyz, d, K, R, C, **kw)
        assert len(pairs) == n, (f, pairs)
