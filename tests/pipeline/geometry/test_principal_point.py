"""Non-square cameras (fx != fy, cx != cy, a skew term): every projection of the library
against the pinhole written out by hand in the test, ``u = fx x/z + s y/z + cx`` and
``v = fy y/z + cy``. A camera with fx = fy and cx = cy cannot tell a swapped principal point
or focal length from the right one; these can (issue 31)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.geometry.camera import (
    FrameCamera,
    Pose,
    ideal_intrinsics,
    ideal_pixels,
    project_world,
    rays_world,
)
from pipeline.resect.resection import (
    estimate_pose,
    project_points,
    reprojection_jacobian,
    reprojection_residuals,
)

FX, FY, CX, CY, SKEW = 812.0, 655.0, 301.5, 466.25, 3.0
W, H = 640, 900


def _hand(Xc, *, fx=FX, fy=FY, cx=CX, cy=CY, s=0.0):
    """The pinhole by hand, one point at a time (no numpy broadcasting to share a bug with)."""
    out = []
    for x, y, z in Xc:
        out.append((fx * x / z + s * y / z + cx, fy * y / z + cy))
    return np.array(out)


def _points_in_front(rng, n=25):
    return np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-4, 4, n), rng.uniform(8, 30, n)])


def _pose(rng):
    R = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
    return R, rng.normal(0, 5, 3)


def test_frame_camera_projects_and_unprojects_a_non_square_camera_by_hand():
    cam = FrameCamera(W, H, FX, FY, CX, CY)
    rng = np.random.default_rng(1)
    Xc = _points_in_front(rng)
    np.testing.assert_allclose(cam.project(Xc), _hand(Xc), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(cam.K, [[FX, 0, CX], [0, FY, CY], [0, 0, 1]])
    # the principal point is where the boresight lands
    np.testing.assert_allclose(cam.project([0.0, 0.0, 5.0]), [CX, CY], atol=1e-12)
    rays = cam.unproject(_hand(Xc))
    np.testing.assert_allclose(rays, Xc / np.linalg.norm(Xc, axis=1, keepdims=True), atol=1e-12)


def test_a_distorted_non_square_camera_applies_fx_fy_cx_cy_after_the_distortion():
    k1, p1, p2 = -0.08, 1e-3, -2e-3
    cam = FrameCamera(W, H, FX, FY, CX, CY, k1=k1, p1=p1, p2=p2)
    rng = np.random.default_rng(2)
    Xc = _points_in_front(rng)
    x, y = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
    r2 = x * x + y * y
    xd = x * (1 + k1 * r2) + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * (1 + k1 * r2) + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    np.testing.assert_allclose(cam.project(Xc), np.column_stack([FX * xd + CX, FY * yd + CY]),
                               atol=1e-9)


def test_opencv_and_scaled_forms_keep_the_axes_apart():
    cam = FrameCamera(W, H, FX, FY, CX, CY)
    K, _ = cam.to_opencv()
    np.testing.assert_allclose(K, [[FX, 0, CX - 0.5], [0, FY, CY - 0.5], [0, 0, 1]])
    back = FrameCamera.from_opencv(K, np.zeros(5), W, H)
    assert (back.fx, back.fy, back.cx, back.cy) == (FX, FY, CX, CY)
    half = cam.scaled(0.5)
    assert (half.fx, half.fy, half.cx, half.cy) == (FX / 2, FY / 2, CX / 2, CY / 2)


def test_world_projection_and_rays_of_a_non_square_camera():
    cam = FrameCamera(W, H, FX, FY, CX, CY)
    rng = np.random.default_rng(3)
    R, t = _pose(rng)
    pose = Pose(R, t)
    Xc = _points_in_front(rng)
    Xw = (Xc - t) @ R  # R^T (Xc - t)
    uv, front = project_world(cam, pose, Xw)
    assert front.all()
    np.testing.assert_allclose(uv, _hand(Xc), atol=1e-8)
    o, d = rays_world(cam, pose, _hand(Xc))
    # each ray from the centre passes through its world point
    v = Xw - o
    np.testing.assert_allclose(d, v / np.linalg.norm(v, axis=1, keepdims=True), atol=1e-10)


def test_resection_projection_and_residuals_with_skew_and_offset_principal_point():
    K = np.array([[FX, SKEW, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(4)
    R, t = _pose(rng)
    Xc = _points_in_front(rng)
    Xw = (Xc - t) @ R
    uv, z = project_points(K, R, t, Xw)
    np.testing.assert_allclose(uv, _hand(Xc, s=SKEW), atol=1e-8)
    np.testing.assert_allclose(z, Xc[:, 2], atol=1e-10)
    shift = np.array([0.25, -0.75])
    np.testing.assert_allclose(reprojection_residuals(uv + shift, Xw, K, R, t),
                               np.broadcast_to(shift, uv.shape), atol=1e-8)


def test_reprojection_jacobian_equals_central_differences_of_the_hand_projection():
    K = np.array([[FX, SKEW, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(5)
    R, t = _pose(rng)
    Xw = (_points_in_front(rng, 6) - t) @ R
    C = -R.T @ t

    def hand_world(phi, C_):
        R_ = Rotation.from_rotvec(phi).as_matrix() @ R
        return _hand(Xw @ R_.T - R_ @ C_, s=SKEW)

    J = reprojection_jacobian(Xw, K, R, t)
    h = 1e-6
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        plus = hand_world(e[:3], C + e[3:])
        minus = hand_world(-e[:3], C - e[3:])
        np.testing.assert_allclose(J[:, :, k], (plus - minus) / (2 * h), rtol=1e-5, atol=1e-4)


def test_ideal_intrinsics_and_pixels_of_a_non_square_camera():
    k1 = -0.05
    cam = FrameCamera(W, H, FX, FY, CX, CY, k1=k1)
    K = ideal_intrinsics(cam)
    np.testing.assert_array_equal(K, [[FX, 0, CX], [0, FY, CY], [0, 0, 1]])
    # a distorted pixel maps to the ideal pinhole pixel of the same ray, by hand
    rng = np.random.default_rng(6)
    Xc = _points_in_front(rng)
    ideal = ideal_pixels(cam, K, cam.project(Xc))
    np.testing.assert_allclose(ideal, _hand(Xc), atol=1e-6)
    # another pinhole K' (different fx, fy, cx, cy): the same rays on its grid
    K2 = np.array([[500.0, 0.0, 200.0], [0.0, 700.0, 350.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(ideal_pixels(cam, K2, cam.project(Xc)),
                               _hand(Xc, fx=500.0, fy=700.0, cx=200.0, cy=350.0), atol=1e-6)


class _Linearised:
    """A camera with no ``K`` attribute (as the Apollo Metric model): ideal_intrinsics must
    linearise its projection."""

    def project(self, X):
        X = np.asarray(X, float)
        return np.column_stack([FX * X[:, 0] / X[:, 2] + CX, FY * X[:, 1] / X[:, 2] + CY])


def test_ideal_intrinsics_linearises_a_camera_without_K():
    np.testing.assert_allclose(ideal_intrinsics(_Linearised()),
                               [[FX, 0, CX], [0, FY, CY], [0, 0, 1]], rtol=1e-6)


@pytest.mark.parametrize("method", ["pycolmap", "opencv-usac_magsac"])
def test_resection_recovers_the_pose_of_a_non_square_camera(method):
    """Exact correspondences projected by hand through a non-square K: each estimator
    returns the true centre (a swapped principal point moves it by kilometres)."""
    K = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(7)
    R, t = _pose(rng)
    Xc = np.column_stack([rng.uniform(-8, 8, 40), rng.uniform(-12, 12, 40),
                          rng.uniform(95, 110, 40)])
    Xw = (Xc - t) @ R
    uv = _hand(Xc)
    est = estimate_pose(uv, Xw, K, method=method, width=W, height=H, max_error_px=2.0,
                        min_inliers=8, seed=0)
    assert est
    np.testing.assert_allclose(est.center_km, -R.T @ t, atol=1e-3)
