"""Tests of pipeline.geometry.camera: the OpenCV-family camera, poses, rays meeting the Moon."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.geometry.camera import (
    FrameCamera,
    Pose,
    camera_from_sidecar,
    footprint,
    ground_sample_distance_km,
    image_border_uv,
    intersect_dem,
    intersect_sphere,
    project_world,
    rays_world,
)
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz, xyz_to_latlon

# strong but invertible distortion over the whole image (|x| <= 0.55, |y| <= 0.45)
CAM = FrameCamera(1000, 800, 900.0, 910.0, 500.3, 400.2, k1=-0.21, k2=0.06, k3=-0.01,
                  p1=1.2e-3, p2=-2.1e-3)


def _grid(cam, n=41):
    u, v = np.meshgrid(np.linspace(0, cam.width, n), np.linspace(0, cam.height, n))
    return np.stack([u.ravel(), v.ravel()], -1)


def test_project_unproject_round_trip_1e9():
    uv = _grid(CAM)
    rays = CAM.unproject(uv)
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)
    back = CAM.project(rays * 7.5)
    assert np.max(np.abs(back - uv)) < 1e-9
    rng = np.random.default_rng(1)
    X = np.c_[rng.uniform(-0.5, 0.5, (500, 2)), np.ones(500)] * rng.uniform(1, 100, (500, 1))
    again = CAM.project(CAM.unproject(CAM.project(X)) * 3.0)
    assert np.max(np.abs(again - CAM.project(X))) < 1e-9


def test_distortion_matches_cv2_project_points():
    rng = np.random.default_rng(2)
    X = np.c_[rng.uniform(-0.55, 0.55, (300, 2)), np.ones(300)] * rng.uniform(2, 9, (300, 1))
    K, dist = CAM.to_opencv()
    cv_uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, dist)
    # OpenCV puts pixel centres at integers, this project at +0.5
    assert np.max(np.abs(cv_uv[:, 0] + 0.5 - CAM.project(X))) < 1e-9
    # and cv2.undistortPoints inverts it as ours does (OpenCV iterates to ~1e-6 only)
    uv = CAM.project(X)
    und = cv2.undistortPoints((uv - 0.5).reshape(-1, 1, 2), K, dist,
                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200,
                                        1e-14))[:, 0]
    assert np.max(np.abs(und - X[:, :2] / X[:, 2:])) < 1e-6
    assert np.max(np.abs(CAM.undistort(CAM.distort(X[:, :2] / X[:, 2:]))
                         - X[:, :2] / X[:, 2:])) < 1e-12


def test_fold_back_is_refused():
    barrel = FrameCamera(1000, 1000, 500.0, 500.0, 500.0, 500.0, k1=-0.3)
    r_lim = barrel.max_radius_norm  # d/dr r(1 - 0.3 r^2) = 0 at r = 1/sqrt(0.9)
    assert r_lim == pytest.approx(1 / np.sqrt(0.9), rel=1e-3)
    uv = barrel.project(np.array([[0.5, 0.0, 1.0], [1.6, 0.0, 1.0]]))
    assert np.all(np.isfinite(uv[0])) and np.all(np.isnan(uv[1]))
    assert CAM.max_radius_norm > 0.71  # beyond the image corners (0.709)
    assert np.isinf(FrameCamera(10, 10, 5, 5, 5, 5, k1=0.1).max_radius_norm)


def test_opencv_and_pycolmap_interop():
    K, dist = CAM.to_opencv()
    assert FrameCamera.from_opencv(K, dist, 1000, 800) == CAM
    pc = CAM.to_pycolmap()
    assert pc.model.name == "FULL_OPENCV"
    X = np.c_[np.random.default_rng(3).uniform(-0.5, 0.5, (50, 2)), np.ones(50)] * 4.0
    assert np.max(np.abs(pc.img_from_cam(X) - CAM.project(X))) < 1e-9
    assert FrameCamera.from_pycolmap(pc) == CAM
    simple = FrameCamera(640, 480, 500, 500, 320, 240, k1=0.1, p2=0.01)
    assert simple.to_pycolmap().model.name == "OPENCV"
    assert FrameCamera.from_pycolmap(simple.to_pycolmap()) == simple


def test_dict_round_trip_and_sidecar_errors():
    assert camera_from_sidecar(CAM.to_dict()) == CAM
    plain = FrameCamera(10, 10, 5, 5, 5, 5)
    assert "distortion" not in plain.to_dict()
    assert camera_from_sidecar(plain.to_dict()) == plain
    bad = CAM.to_dict()
    del bad["fx"]
    with pytest.raises(InputError, match="camera.fx"):
        camera_from_sidecar(bad, path="x.json")
    with pytest.raises(InputError, match="camera.model"):
        camera_from_sidecar({**CAM.to_dict(), "model": "fisheye"})
    with pytest.raises(InputError, match="k1"):
        camera_from_sidecar({**CAM.to_dict(), "distortion": {"model": "opencv", "k1": "a"}})
    with pytest.raises(ValueError):
        FrameCamera(10, 10, -1, 5, 5, 5)


def test_scaled_camera_sees_the_same_rays():
    half = CAM.scaled(0.5)
    uv = _grid(CAM, 9)
    assert np.allclose(half.unproject(uv * 0.5), CAM.unproject(uv), atol=1e-12)


def test_pose_centre_and_checks():
    rng = np.random.default_rng(4)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    C = np.array([1800.0, 20.0, -30.0])
    pose = Pose.from_center(R, C)
    assert np.allclose(pose.center_km, C)
    assert np.allclose(pose.transform(C), 0.0, atol=1e-9)
    assert Pose.from_dict(pose.to_dict()).t == pytest.approx(pose.t)
    with pytest.raises(ValueError):
        Pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(InputError):
        Pose.from_dict({"position_km": [0, 0, 0]})


def _nadir_pose(lat, lon, alt_km, *, heading_deg=0.0):
    C = latlon_to_xyz(lat, lon, alt_km)
    z = -C / np.linalg.norm(C)
    north = np.array([0.0, 0.0, 1.0]) - z * z[2]
    north /= np.linalg.norm(north)
    east = np.cross(north, -z)  # right-handed local frame
    a = np.radians(heading_deg)
    y = -(np.cos(a) * north + np.sin(a) * east)  # image "down" = south at heading 0
    x = np.cross(y, z)
    return Pose.from_center(np.array([x, y, z]), C)


def test_project_world_and_rays_are_consistent():
    pose = _nadir_pose(-20.0, 145.0, 119.0, heading_deg=30.0)
    cam = FrameCamera(1012, 1012, 672.2, 672.2, 506.0, 506.0, k1=-0.01)
    uv = _grid(cam, 7)
    o, d = rays_world(cam, pose, uv)
    X = intersect_sphere(o, d)
    assert np.allclose(np.linalg.norm(X, axis=1), R_MOON_KM)
    uv2, front = project_world(cam, pose, X)
    assert front.all() and np.max(np.abs(uv2 - uv)) < 1e-8
    behind = pose.center_km * 2.0
    uvb, fb = project_world(cam, pose, behind[None])
    assert not fb[0] and np.all(np.isnan(uvb))
    # centre pixel looks at nadir; north is up in the image at heading 0
    pose0 = _nadir_pose(-20.0, 145.0, 119.0)
    up = latlon_to_xyz(-19.9, 145.0)
    uvn, _ = project_world(cam, pose0, up[None])
    assert uvn[0, 1] < 506.0 and abs(uvn[0, 0] - 506.0) < 1e-6


def test_intersect_sphere_cases():
    o = np.array([[2000.0, 0, 0], [2000.0, 0, 0], [0.0, 0, 0], [2000.0, 0, 0]])
    d = np.array([[-1.0, 0, 0], [0.0, 1.0, 0], [0.0, 0, 3.0], [1.0, 0, 0]])
    X = intersect_sphere(o, d)
    assert np.allclose(X[0], [R_MOON_KM, 0, 0])
    assert np.all(np.isnan(X[1])) and np.all(np.isnan(X[3]))  # miss; sphere behind
    assert np.allclose(X[2], [0, 0, R_MOON_KM])  # from inside: the exit point
    # tangent-ish grazing ray just inside the limb
    Xg = intersect_sphere([[2000.0, R_MOON_KM - 1e-3, 0]], [[-1.0, 0, 0]])
    assert np.isclose(np.linalg.norm(Xg[0]), R_MOON_KM)


class _WavyDem:
    """h = 2 + 1.5 sin(3 lat) cos(2 lon) + 0.8 cos(25 lat) km: ~13 km wavelength ripples."""

    height_range_km = (-0.3, 4.3)
    pixel_size_km = 2.0

    def height_km(self, lat, lon):
        la, lo = np.radians(lat), np.radians(lon)
        return 2.0 + 1.5 * np.sin(3 * la) * np.cos(2 * lo) + 0.8 * np.cos(25 * la)


class _FlatDem:
    def __init__(self, h):
        self.h = h

    def height_km(self, lat, lon):
        return np.full(np.shape(lat), self.h)


def test_intersect_dem_flat_equals_sphere():
    pose = _nadir_pose(10.0, -30.0, 100.0)
    cam = FrameCamera(200, 200, 100.0, 100.0, 100.0, 100.0)
    o, d = rays_world(cam, pose, _grid(cam, 9))
    X = intersect_dem(o, d, _FlatDem(1.25), height_range_km=(1.0, 2.0))
    assert np.max(np.abs(X - intersect_sphere(o, d, radius_km=R_MOON_KM + 1.25))) < 1e-6


@pytest.mark.parametrize("off_nadir_deg", [0.0, 40.0, 65.0, 72.0])
def test_intersect_dem_oblique_first_hit(off_nadir_deg):
    dem = _WavyDem()
    C = latlon_to_xyz(5.0, 20.0, 60.0)
    down = -C / np.linalg.norm(C)
    side = np.cross(down, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    rng = np.random.default_rng(5)
    a = np.radians(off_nadir_deg + rng.uniform(-2, 2, 64))
    t = rng.uniform(-0.3, 0.3, 64)
    perp = np.cross(down, side)
    dirs = (np.cos(a)[:, None] * down + np.sin(a)[:, None] * side
            + np.sin(t)[:, None] * perp)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.broadcast_to(C, dirs.shape)
    X = intersect_dem(origins, dirs, dem, step_km=0.5, tol_km=1e-9)
    ok = np.all(np.isfinite(X), axis=1)
    assert ok.all()
    lat, lon, h = xyz_to_latlon(X)
    assert np.max(np.abs(h - dem.height_km(lat, lon))) < 1e-6
    # first hit: no point of the ray before it lies under the surface (dense check)
    s_hit = np.linalg.norm(X - origins, axis=1)
    for k in range(0, 64, 8):
        s = np.linspace(0.0, s_hit[k] - 1e-3, 4000)
        P = origins[k] + s[:, None] * dirs[k]
        la, lo, hh = xyz_to_latlon(P)
        assert np.all(hh - dem.height_km(la, lo) > -1e-9)


def test_intersect_dem_miss_and_grazing():
    dem = _WavyDem()
    o = np.array([[R_MOON_KM + 100.0, 0.0, 0.0]])
    assert np.all(np.isnan(intersect_dem(o, [[1.0, 0.0, 0.0]], dem)))  # away from the Moon
    # through the shell above the highest terrain at its closest approach: no hit
    d = np.array([[0.0, 1.0, 0.0]])
    o2 = np.array([[R_MOON_KM + 4.5, -500.0, 0.0]])
    assert np.all(np.isnan(intersect_dem(o2, d, dem)))


def test_footprint_and_gsd_nadir():
    pose = _nadir_pose(-20.0, 145.0, 100.0)
    f = 1000.0
    cam = FrameCamera(1000, 1000, f, f, 500.0, 500.0)
    latlon, X = footprint(cam, pose, n_edge=8)
    assert latlon.shape == (32, 2) and X.shape == (32, 3)
    assert np.allclose(np.linalg.norm(X, axis=1), R_MOON_KM)
    assert latlon[:, 0].min() < -20 < latlon[:, 0].max()
    assert latlon[:, 1].min() < 145 < latlon[:, 1].max()
    # the top edge is north of the bottom edge (north up at heading 0)
    assert latlon[:8, 0].mean() > latlon[16:24, 0].mean()
    gsd = ground_sample_distance_km(cam, pose)
    assert gsd == pytest.approx(100.0 / f, rel=1e-3)
    with_dem = ground_sample_distance_km(cam, pose, dem=_FlatDem(2.0))
    assert with_dem == pytest.approx(98.0 / f, rel=1e-3)
    assert image_border_uv(10, 20, n_edge=2).tolist()[:3] == [[0, 0], [5, 0], [10, 0]]


def test_footprint_limb_rays_left_out():
    C = latlon_to_xyz(0.0, 0.0, 3000.0)
    z = -C / np.linalg.norm(C)
    pose = Pose.from_center(np.array([[0, 1.0, 0], [0, 0, -1.0], z]), C)
    # the Moon's radius seen from 4737 km is 21.5 deg: edge midpoints (20 deg) hit, corners not
    wide = FrameCamera(100, 100, 137.4, 137.4, 50.0, 50.0)
    latlon, _ = footprint(wide, pose, n_edge=4)
    assert len(latlon) == 4
    narrow_off = Pose.from_center(np.array([[0, 1.0, 0], [z[0], 0, 0], [0, 0, 1.0]]), C)
    with pytest.raises(ValueError, match="fewer than 3"):
        footprint(FrameCamera(100, 100, 1e4, 1e4, 50, 50), narrow_off)
