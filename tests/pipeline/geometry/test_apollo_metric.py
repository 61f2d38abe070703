"""Tests of pipeline.geometry.apollo_metric: interior orientation, ISIS distortion, renderings."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.geometry.apollo_metric import (
    FOCAL_LENGTH_MM,
    AlphaCube,
    ApolloMetricCamera,
    ApolloMetricDistortion,
    fit_interior_orientation,
)
from pipeline.geometry.camera import camera_from_sidecar

# NaifKeywords of the Apollo 15 Metric cubes (apollo15_metric_v2.0001.ti + addendum 002)
NAIF = {
    "INS-915240_FOCAL_LENGTH": 76.054, "INS-915240_PIXEL_PITCH": 0.005,
    "INS-915240_TRANSX": [0.0, -0.005, 0.0], "INS-915240_TRANSY": [0.0, 0.0, 0.005],
    "INS-915240_PP": [-0.006, -0.002],
    "INS-915240_OD_K": [-1.3361854e-06, 5.2261757e-10, -5.0728336e-14],
    "INS-915240_DECENTER": [-5.4958195e-07, -4.608942e-11, 2.965907],
}
CROP_0297 = AlphaCube(22900, 22900, 7996.5, 3996.5, 15984.5, 11984.5, 500, 500)
DIST = ApolloMetricDistortion((-0.006, -0.002), tuple(NAIF["INS-915240_OD_K"]),
                              tuple(NAIF["INS-915240_DECENTER"]))


def _isis_distort(ux, uy, d: ApolloMetricDistortion):
    """ISIS ApolloMetricDistortionMap::SetUndistortedFocalPlane (fixed-point, 1e-6 mm)."""
    k1, k2, k3 = d.od_k
    j1, j2, t0 = d.decenter
    xt, yt = ux, uy
    for _ in range(50):
        rr = xt * xt + yt * yt
        dr = k1 * rr + k2 * rr**2 + k3 * rr**3
        dt = j1 * rr + j2 * rr**2
        xn = ux - (xt * dr - dt * np.sin(t0))
        yn = uy - (yt * dr + dt * np.cos(t0))
        done = abs(xn - xt) <= 1e-6 and abs(yn - yt) <= 1e-6
        xt, yt = xn, yn
        if done:
            break
    return xt + d.pp_mm[0], yt + d.pp_mm[1]


def test_distortion_inverse_and_isis_agreement():
    g = np.linspace(-57.0, 57.0, 25)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    d = DIST.distort_mm(xy)
    assert np.max(np.abs(DIST.undistort_mm(d) - xy)) < 1e-12
    ref = np.array([_isis_distort(x, y, DIST) for x, y in xy])
    assert np.max(np.abs(ref - d)) < 2e-6  # ISIS stops at 1e-6 mm
    # size of the effect: a few micrometres to tens of micrometres at the format corners
    shift = np.linalg.norm(d - DIST.pp_mm - xy, axis=1)
    assert 1e-3 < shift.max() < 0.1


def test_alpha_cube_and_pinhole_equivalent():
    full = ApolloMetricCamera.from_naif_keywords(NAIF, AlphaCube.full_frame(1012, 1012))
    scale = 22900 / 1012
    assert full.fx == pytest.approx(FOCAL_LENGTH_MM / (0.005 * scale), rel=1e-12)
    assert full.fx == pytest.approx(672.198, abs=1e-3) and full.fy == full.fx
    # principal point: ISIS detector origin 11450 (1-based) + PP offset
    assert full.cx == pytest.approx((11450 + 0.006 / 0.005 - 0.5) / scale, abs=1e-9)
    assert full.cy == pytest.approx((11450 - 0.002 / 0.005 - 0.5) / scale, abs=1e-9)
    crop = ApolloMetricCamera.from_naif_keywords(NAIF, CROP_0297)
    assert crop.fx == pytest.approx(FOCAL_LENGTH_MM / (0.005 * 15.976), rel=1e-12)
    # a scan point seen in the crop and in the full frame gives the same ray
    uv_crop = np.array([[0.0, 0.0], [250.0, 250.0], [500.0, 123.4]])
    s_alpha = CROP_0297.beta_to_alpha_isis(uv_crop)
    uv_full = (s_alpha - 0.5) / scale
    assert np.allclose(crop.unproject(uv_crop), full.unproject(uv_full), atol=1e-13)
    assert np.allclose(full.for_rendering(CROP_0297).px_to_mm, crop.px_to_mm, atol=1e-12)


def test_camera_round_trip_and_axes():
    cam = ApolloMetricCamera.from_naif_keywords(NAIF, AlphaCube.full_frame(1012, 1012))
    g = np.linspace(0, 1012, 31)
    uv = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    rays = cam.unproject(uv)
    assert np.max(np.abs(cam.project(rays * 119.0) - uv)) < 1e-9
    # +x right, +y down, +z forward: increasing u -> increasing X, increasing v -> Y
    r = cam.unproject(np.array([[cam.cx + 100, cam.cy], [cam.cx, cam.cy + 100]]))
    assert r[0, 0] > 0 and abs(r[0, 1]) < 1e-4 and r[1, 1] > 0 and np.all(r[:, 2] > 0)
    assert np.allclose(cam.undistort(cam.distort(rays[:, :2] / rays[:, 2:])),
                       rays[:, :2] / rays[:, 2:], atol=1e-14)
    # at PNG scale the distortion is under a pixel
    ideal = np.stack([cam.fx * rays[:, 0] / rays[:, 2] + cam.cx,
                      cam.fy * rays[:, 1] / rays[:, 2] + cam.cy], -1)
    assert 0.01 < np.max(np.abs(ideal - uv)) < 1.0


def test_dict_round_trip_and_checks():
    cam = ApolloMetricCamera.from_naif_keywords(NAIF, CROP_0297)
    d = cam.to_dict()
    assert d["model"] == "pinhole" and d["distortion"]["model"] == "apollo_metric"
    back = camera_from_sidecar(d)
    assert isinstance(back, ApolloMetricCamera)
    uv = np.array([[10.0, 20.0], [400.0, 300.0]])
    assert np.allclose(back.unproject(uv), cam.unproject(uv), atol=1e-15)
    with pytest.raises(InputError, match="camera.fx"):
        camera_from_sidecar({**d, "fx": d["fx"] + 1.0})
    with pytest.raises(InputError, match="interior_orientation"):
        camera_from_sidecar({k: v for k, v in d.items() if k != "interior_orientation"})
    with pytest.raises(InputError, match="TRANSX"):
        ApolloMetricCamera.from_naif_keywords({}, CROP_0297)


def test_fit_interior_orientation_recovers_affine():
    """Fiducial/reseau IO: the 11 x 11 reseau grid (10.03 mm pitch), marks measured in a
    rotated, slightly sheared scan with 0.3 px noise."""
    g = (np.arange(11) - 5) * 10.028
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    a = np.radians(0.4)
    true = np.array([[-200.0 * np.cos(a), 200.0 * np.sin(a) * 1.001, 11450.2],
                     [200.0 * np.sin(a), 200.0 * np.cos(a), 11449.1]])  # mm -> px
    rng = np.random.default_rng(7)
    uv = xy @ true[:, :2].T + true[:, 2] + rng.normal(0, 0.3, xy.shape)
    A, res = fit_interior_orientation(uv, xy)
    M = np.linalg.inv(np.vstack([true, [0, 0, 1]]))[:2]
    assert np.allclose(A[:, :2], M[:, :2], rtol=1e-4, atol=1e-7)  # 2e-5 of the scale
    rms_px = np.sqrt(np.mean(np.sum(res**2, axis=1))) / 0.005
    assert 0.2 < rms_px < 0.5  # the noise, not a model error
    cam = ApolloMetricCamera(22900, 22900, A, distortion=DIST, source={"kind": "fiducials"})
    assert cam.fx == pytest.approx(FOCAL_LENGTH_MM / 0.005, rel=1e-3)
    nominal = ApolloMetricCamera.from_naif_keywords(NAIF, AlphaCube.identity())
    refit, res2 = nominal.with_fiducials(uv, xy)
    assert np.allclose(refit.px_to_mm, A) and np.allclose(res2, res)
    assert refit.source["kind"] == "fiducial_fit" and refit.distortion == nominal.distortion
    with pytest.raises(ValueError):
        fit_interior_orientation(uv[:2], xy[:2])
