"""The OpenCV baseline resection (estimate_pose_opencv) and the estimator dispatch on an exact
scene with planted outliers at known offsets: which points are inliers is known in advance
(a point displaced by 3 px stays within the 4 px threshold, one displaced by 6 px or more does
not), so each RANSAC variant must return exactly that set, the true centre and its name."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.resect.resection import estimate_pose, estimate_pose_opencv

W, H = 1000, 800
K = np.array([[900.0, 0.0, 510.0], [0.0, 880.0, 395.0], [0.0, 0.0, 1.0]])
#: planted displacements (px) of the first rows: 3 px stays an inlier, the others do not
PLANTED = {0: (3.0, 0.0), 1: (0.0, -6.0), 2: (15.0, 12.0), 3: (-40.0, 25.0)}


def _scene(n=40, seed=0):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec([0.05, -0.02, 0.4]).as_matrix()
    C = np.array([10.0, -5.0, -110.0])
    t = -R @ C
    uv = np.column_stack([rng.uniform(40, W - 40, n), rng.uniform(40, H - 40, n)])
    rays = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1],
                            np.ones(n)])
    X = (rays * rng.uniform(100, 120, n)[:, None] - t) @ R
    for i, d in PLANTED.items():
        uv[i] += d
    expected = np.ones(n, bool)
    expected[[1, 2, 3]] = False
    return uv, X, R, C, expected


@pytest.mark.parametrize("method", ["usac_magsac", "usac_default", "ransac"])
def test_each_variant_finds_the_planted_inliers_and_the_true_centre(method):
    uv, X, R, C, expected = _scene()
    est = estimate_pose_opencv(uv, X, K, width=W, height=H, method=method, seed=3)
    assert est and est.reason == "" and est.method == f"opencv-{method}"
    np.testing.assert_array_equal(est.inliers, expected)
    # one inlier is 3 px off: the centre within a few tens of metres, the attitude close
    np.testing.assert_allclose(est.center_km, C, atol=0.1)
    assert np.degrees(np.linalg.norm(Rotation.from_matrix(est.R @ R.T).as_rotvec())) < 0.02
    again = estimate_pose_opencv(uv, X, K, width=W, height=H, method=method, seed=3)
    np.testing.assert_array_equal(again.R, est.R)
    np.testing.assert_array_equal(again.t, est.t)


def test_the_threshold_decides_which_planted_points_are_inliers():
    uv, X, _, _, expected = _scene()
    tight = estimate_pose_opencv(uv, X, K, width=W, height=H, max_error_px=2.0)
    assert tight and not tight.inliers[0] and tight.inliers[4:].all()
    loose = estimate_pose_opencv(uv, X, K, width=W, height=H, max_error_px=8.0)
    assert loose.inliers[0] and loose.inliers[1] and not loose.inliers[2]


def test_too_few_correspondences_or_inliers_are_refused_with_the_reason():
    uv, X, *_ = _scene()
    few = estimate_pose_opencv(uv[4:9], X[4:9], K, min_inliers=6)
    assert not few and few.reason == "only 5 correspondences"
    assert few.method == "opencv-usac_magsac"
    three = estimate_pose_opencv(uv[4:7], X[4:7], K, min_inliers=3)
    assert not three and three.reason == "only 3 correspondences"
    four = estimate_pose_opencv(uv[4:8], X[4:8], K, min_inliers=4)
    assert four.reason != "only 4 correspondences"
    many = estimate_pose_opencv(uv, X, K, min_inliers=39)  # 37 inliers
    assert not many and many.method == "opencv-usac_magsac"
    assert many.reason == "RANSAC failed (37 inliers)"
    assert many.time_s > 0


def test_random_correspondences_give_a_falsy_estimate():
    rng = np.random.default_rng(5)
    uv = np.column_stack([rng.uniform(0, W, 30), rng.uniform(0, H, 30)])
    X = rng.normal(0, 50, (30, 3)) + [0.0, 0.0, 1800.0]
    est = estimate_pose_opencv(uv, X, K, min_inliers=20)
    assert not est and est.method == "opencv-usac_magsac"
    assert est.reason == "RANSAC failed (4 inliers)"  # measured; any count < 20 would do


def test_the_dispatch_passes_the_variant_and_the_options_on():
    uv, X, _, C, expected = _scene()
    est = estimate_pose(uv, X, K, method="opencv-ransac", width=W, height=H, seed=1)
    assert est.method == "opencv-ransac"
    np.testing.assert_array_equal(est.inliers, expected)
    few = estimate_pose(uv[4:9], X[4:9], K, method="opencv-usac_default", min_inliers=6)
    assert few.reason == "only 5 correspondences" and few.method == "opencv-usac_default"
    col = estimate_pose(uv, X, K, width=W, height=H)
    assert col.method == "pycolmap"
    np.testing.assert_array_equal(col.inliers, expected)
    with pytest.raises(ValueError, match=r"^unknown resection method 'foo'$"):
        estimate_pose(uv, X, K, method="foo")
    with pytest.raises(ValueError, match=r"^method must be one of \['ransac', 'usac_default', "
                                         r"'usac_magsac'\], got 'magic'$"):
        estimate_pose_opencv(uv, X, K, method="magic")
