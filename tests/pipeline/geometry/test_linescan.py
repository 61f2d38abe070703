"""Line-scan camera: caches against known functions, a synthetic orbit against closed-form
geometry, and the real LRO NAC cube (round trip over every pixel)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.geometry.linescan import (
    LineScanCamera,
    LineScanDetector,
    PositionCache,
    RotationCache,
    hermite_interpolate,
    lagrange_interpolate,
    slerp_matrices,
)
from pipeline.geometry.selenography import R_MOON_KM

NAC = "images/lro_nac/M143947267L.cal.echo.crop.cub"


# -- caches ------------------------------------------------------------------------------------
def test_hermite_is_exact_for_cubics_and_its_derivative_too():
    rng = np.random.default_rng(3)
    c = rng.normal(size=(4, 3))
    t_rec = np.array([0.0, 0.7, 1.1, 2.5])

    def f(t):
        return c[0] + np.outer(t, c[1]) + np.outer(t**2, c[2]) + np.outer(t**3, c[3])

    def df(t):
        return c[1] + np.outer(2 * t, c[2]) + np.outer(3 * t**2, c[3])

    t = np.linspace(0.0, 2.5, 101)
    val, der = hermite_interpolate(t_rec, f(t_rec), df(t_rec), t)
    assert np.abs(val - f(t)).max() < 1e-12
    assert np.abs(der - df(t)).max() < 1e-11
    # a quartic is not reproduced between records: the test can fail
    val4, _ = hermite_interpolate(t_rec, f(t_rec) + t_rec[:, None] ** 4, df(t_rec), t)
    assert np.abs(val4 - f(t)).max() > 1e-3


def test_lagrange_is_exact_below_its_order():
    t_rec = np.linspace(0, 10, 12)
    poly = np.polynomial.Polynomial([1.0, -2.0, 0.5, 0.1, -0.01])
    t = np.linspace(0.3, 9.7, 50)
    got = lagrange_interpolate(t_rec, poly(t_rec)[:, None], t, order=8)[:, 0]
    assert np.abs(got - poly(t)).max() < 1e-9


def test_position_cache_kinds():
    t_rec = np.array([0.0, 1.0, 2.0])
    p = np.array([[0.0, 0, 0], [1.0, 2, 3], [2.0, 4, 6]])
    lin = PositionCache(et=t_rec, position_km=p)
    assert np.allclose(lin.at([0.5, 1.5]), [[0.5, 1, 1.5], [1.5, 3, 4.5]])
    # epoch offsets give the same positions
    assert np.allclose(lin.at([0.5 - 100.0], epoch=100.0), [[0.5, 1, 1.5]])
    coef = np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]])  # 1 + 0 x, 2 x, 3 x^2
    poly = PositionCache(et=[5.0], position_km=[[np.nan] * 3], kind="polynomial",
                         coefficients=coef, base_time=5.0, time_scale=2.0)
    assert np.allclose(poly.at([9.0]), [[1.0, 4.0, 12.0]])  # x = (9 - 5) / 2 = 2
    with pytest.raises(ValueError):
        PositionCache(et=t_rec, position_km=p, kind="hermite")  # no velocities


def test_slerp_follows_a_constant_rate_rotation_exactly():
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    rate = np.radians(3.0)  # rad/s

    def rot(t):
        return Rotation.from_rotvec(np.outer(t, rate * axis)) * Rotation.from_euler(
            "zyx", [10, 20, 30], degrees=True)

    t_rec = np.array([0.0, 2.0, 5.0])
    q = rot(t_rec).as_quat()[:, [3, 0, 1, 2]]
    t = np.linspace(-1.0, 6.0, 29)  # extrapolated at both ends too
    assert np.abs(slerp_matrices(t_rec, q, t) - rot(t).as_matrix()).max() < 1e-12
    # the same records with a constant rotation in front
    c = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    got = RotationCache(et=t_rec, quaternions=q, constant=c).at(t)
    assert np.abs(got - c @ rot(t).as_matrix()).max() < 1e-12


# -- a synthetic polar orbit with closed-form geometry -------------------------------------------
ALT_KM, FOCAL_MM, PITCH_MM, K_DIST = 50.0, 700.0, 0.007, 2e-5
W, H, RATE_S = 600, 500, 4e-4


def _orbit_camera(*, kind="hermite", distortion="lro_nac"):
    """Circular polar orbit in the x-z plane, nadir pointing, detector across track (+y)."""
    r = R_MOON_KM + ALT_KM
    omega = np.sqrt(4902.8 / r**3)  # rad/s
    t_rec = np.linspace(-0.1, W * 0 + H * RATE_S + 0.1, 9)
    ang = omega * t_rec
    pos = r * np.c_[np.cos(ang), np.zeros_like(ang), np.sin(ang)]
    vel = r * omega * np.c_[-np.sin(ang), np.zeros_like(ang), np.cos(ang)]
    mats = []
    for p in pos:
        z = -p / np.linalg.norm(p)
        y = np.array([0.0, 1.0, 0.0])
        x = np.cross(y, z)
        mats.append(np.array([x, y, z]))  # rows: instrument axes in J2000
    q = Rotation.from_matrix(np.array(mats)).as_quat()[:, [3, 0, 1, 2]]
    det = LineScanDetector(focal_length_mm=FOCAL_MM, transx=(0.0, 0.0, PITCH_MM),
                           transy=(0.0, PITCH_MM, 0.0), boresight_sample=W / 2 + 0.5,
                           distortion=distortion, od_k=(K_DIST,))
    body = RotationCache(et=[t_rec[0], t_rec[-1]], quaternions=[[1.0, 0, 0, 0]] * 2)
    cam = LineScanCamera(width=W, height=H, detector=det, et_start=0.0, line_rate_s=RATE_S,
                         position=PositionCache(et=t_rec, position_km=pos, velocity_km_s=vel,
                                                kind=kind),
                         pointing=RotationCache(et=t_rec, quaternions=q), body=body)
    return cam, r, omega


def _closed_form_ground(u, v, r, omega, *, distortion=True):
    """Ground point of pixel (u, v) from the law of sines, no ray tracing."""
    t = v * RATE_S
    y = PITCH_MM * (u + 0.5 - (W / 2 + 0.5))
    yu = y / (1 + K_DIST * y * y) if distortion else y
    theta = np.arctan2(yu, FOCAL_MM)  # off nadir, towards +y
    e = np.arcsin(r * np.sin(theta) / R_MOON_KM)  # emission angle
    phi = e - theta  # central angle
    n = np.c_[np.cos(omega * t), np.zeros_like(t), np.sin(omega * t)]
    return R_MOON_KM * (np.cos(phi)[:, None] * n + np.sin(phi)[:, None] * [0, 1, 0]), e


def test_image_to_ground_matches_closed_form_orbit_geometry():
    cam, r, omega = _orbit_camera()
    rng = np.random.default_rng(7)
    uv = rng.uniform([0, 0], [W, H], size=(500, 2))
    want, e = _closed_form_ground(uv[:, 0], uv[:, 1], r, omega)
    got = cam.image_to_ground(uv)
    assert np.abs(got - want).max() < 1e-6  # km: 1 mm on the ground
    # without the distortion term the edge pixels move by k y^3 (1.3 cm here), over 10 x the
    # tolerance: the test sees the distortion
    plain, _ = _closed_form_ground(uv[:, 0], uv[:, 1], r, omega, distortion=False)
    assert np.abs(plain - want).max() > 1e-5
    # emission angle of the closed form
    c, _ = cam.state(cam.dt_of_line(uv[:, 1]))
    n = got / np.linalg.norm(got, axis=1, keepdims=True)
    o = (c - got) / np.linalg.norm(c - got, axis=1, keepdims=True)
    assert np.abs(np.degrees(np.arccos(np.sum(n * o, 1))) - np.degrees(np.abs(e))).max() < 1e-7


@pytest.mark.parametrize("kind", ["hermite", "lagrange"])
def test_ground_to_image_inverts_the_closed_form(kind):
    cam, r, omega = _orbit_camera(kind=kind)
    rng = np.random.default_rng(8)
    uv = rng.uniform([0, 0], [W, H], size=(400, 2))
    X, _ = _closed_form_ground(uv[:, 0], uv[:, 1], r, omega)
    got, ok = cam.ground_to_image(X)
    assert ok.all()
    tol = 1e-6 if kind == "hermite" else 1e-4  # Lagrange on 9 records of a circle
    assert np.abs(got - uv).max() < tol


def test_ground_to_image_converges_for_every_pixel_and_refuses_the_unseen():
    cam, r, omega = _orbit_camera()
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(0, H, 5) + 0.5)  # every 5th line
    uv = np.c_[u.ravel(), v.ravel()]
    X = cam.image_to_ground(uv)
    got, ok = cam.ground_to_image(X)
    assert ok.all() and np.abs(got - uv).max() < 1e-7
    # the bracketing fallback on its own reaches the same lines
    v_b, ok_b = cam._bracketed_lines(X[::97], *cam.search_lines(), tol_px=1e-9, n_grid=33,
                                     max_iter=100)
    assert ok_b.all() and np.abs(v_b - uv[::97, 1]).max() < 1e-7
    # points far along the orbit, ahead and behind, never cross the detector in the search
    far = R_MOON_KM * np.array([[0.5, 0.0, 0.866], [0.0, 0.0, -1.0]])
    uv_far, ok_far = cam.ground_to_image(far)
    assert not ok_far.any() and np.isnan(uv_far).all()


def test_pose_at_line_is_the_instantaneous_frame_camera():
    cam, r, omega = _orbit_camera(distortion="none")
    v = 123.4
    pose = cam.pose_at_line(v)
    t = v * RATE_S
    assert np.allclose(pose.center_km, r * np.array([np.cos(omega * t), 0, np.sin(omega * t)]),
                       atol=1e-9)
    # a ground point of that line projects with a pinhole of f / pitch px to its sample
    uv = np.array([[77.7, v], [555.5, v]])
    X = cam.image_to_ground(uv)
    Xc = pose.transform(X)
    fx = FOCAL_MM / PITCH_MM
    assert np.allclose(fx * Xc[:, 0] / Xc[:, 2] + W / 2, uv[:, 0], atol=1e-6)
    assert np.allclose(Xc[:, 1] / Xc[:, 2], 0.0, atol=1e-12)
    assert np.linalg.det(pose.R) > 0


# -- the real LRO NAC cube ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def nac(request):
    shared = request.getfixturevalue("shared_data")
    from pipeline.io.isis import read_linescan_camera

    return read_linescan_camera(shared / NAC)


def test_nac_every_pixel_round_trips(nac):
    u, v = np.meshgrid(np.arange(nac.width) + 0.5, np.arange(nac.height) + 0.5)
    uv = np.c_[u.ravel(), v.ravel()]
    got, ok = nac.ground_to_image(nac.image_to_ground(uv))
    assert ok.all()
    assert np.abs(got - uv).max() < 1e-7


def test_nac_time_and_footprint(nac):
    # the cube's 400 lines lie inside the SPICE tables spiceinit wrote for it
    t0, t1 = nac.position.span
    et = nac.et_of_line([0.5, nac.height - 0.5])
    assert t0 - 0.01 < et[0] < et[1] < t1
    # 0.5 m pixels: 400 samples ~ 0.2 km across track, 400 lines ~ 0.2 km along track
    X = nac.image_to_ground([[0.5, 0.5], [399.5, 0.5], [0.5, 399.5]])
    across = np.linalg.norm(X[1] - X[0])
    along = np.linalg.norm(X[2] - X[0])
    assert 0.15 < across < 0.25 and 0.15 < along < 0.3


@pytest.mark.parametrize("sample_sign", [1.0, -1.0])
def test_local_frame_camera_stands_in_on_a_short_strip(sample_sign):
    """Detector +y with the flight along instrument +x is a mirror image (as the NAC-L);
    the samples read the other way round it is a frame camera's image."""
    cam, r, omega = _orbit_camera(distortion="none")
    det = cam.detector
    flipped = LineScanDetector(focal_length_mm=det.focal_length_mm, transx=det.transx,
                               transy=(0.0, sample_sign * PITCH_MM, 0.0),
                               boresight_sample=det.boresight_sample)
    cam = LineScanCamera(width=W, height=H, detector=flipped, et_start=0.0,
                         line_rate_s=RATE_S, position=cam.position, pointing=cam.pointing,
                         body=cam.body)
    frame, pose, mirrored, residual = cam.local_frame_camera()
    assert mirrored == (sample_sign > 0)
    assert np.nanmax(residual) < 0.5
    assert frame.fx == pytest.approx(FOCAL_MM / PITCH_MM, rel=1e-3)
    # along track: one line is the ground speed x line time seen from the altitude
    v_ground = R_MOON_KM * omega
    assert frame.fy == pytest.approx(ALT_KM / (v_ground * RATE_S), rel=0.01)
    assert np.linalg.det(pose.R) > 0


# -- push frame: the LRO WAC against ISIS's own backplanes --------------------------------------
WAC = "images/lro_wac/M1181493219CE.vis.odd.reduced.cub"
WAC_BACK = "images/lro_wac/back.reduced.cub"


def test_wac_distortion_is_isis_form_and_inverts():
    det = LineScanDetector(focal_length_mm=6.0, transx=(0.0, 0.0, -0.009),
                           transy=(0.0, 0.009, 0.0), boresight_sample=510.0,
                           boresight_line=777.0, distortion="lro_wac",
                           od_k=(0.0114, 1.47e-4, 5.0e-6))
    rng = np.random.default_rng(4)
    xy = rng.uniform(-4.6, 4.6, size=(1000, 2))
    rr = np.sum(xy * xy, axis=1)
    want = xy * (1 + 0.0114 * rr + 1.47e-4 * rr**2 + 5.0e-6 * rr**3)[:, None]
    assert np.abs(det.undistort(xy) - want).max() < 1e-14
    assert np.abs(det.distort(det.undistort(xy)) - xy).max() < 1e-12


@pytest.fixture(scope="module")
def wac(request):
    shared = request.getfixturevalue("shared_data")
    from pipeline.io.imageio import read_image
    from pipeline.io.isis import read_pushframe_camera

    cam = read_pushframe_camera(shared / WAC)
    back = [np.ma.filled(np.ma.asarray(read_image(shared / WAC_BACK, band=k)[0],
                                       dtype=float), np.nan) for k in range(1, 6)]
    u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    return cam, dict(zip(("phase", "emission", "incidence", "lat", "lon"), back,
                         strict=True)), np.c_[u.ravel(), v.ravel()]


def _isis_points(cam, back, uv):
    """ISIS's surface points: where each of our rays crosses ISIS's lat/lon radial line."""
    from pipeline.geometry.selenography import latlon_to_xyz

    o, d = cam.rays_world(uv)
    n = latlon_to_xyz(back["lat"].ravel(), back["lon"].ravel(), 0.0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dn, on, od = np.sum(d * n, 1), np.sum(o * n, 1), np.sum(o * d, 1)
    s = (dn * on - od) / (1 - dn**2)
    p = o + s[:, None] * d
    miss = np.linalg.norm(p - np.sum(p * n, 1)[:, None] * n, axis=1)  # km off the line
    return p, miss


def test_wac_rays_pass_through_isis_ground_points(wac):
    """Every pixel's ray meets ISIS's (lat, lon) radial line within 3 m (0.02 px).

    The ray and the radial line lie nearly in one cross-track plane, so the miss measures
    the along-track agreement (the cross-track one is the phase angle's, below).
    """
    cam, back, uv = wac
    _, miss = _isis_points(cam, back, uv)
    assert np.isfinite(miss).all() and miss.max() < 0.003
    # the pixels one line further along miss by most of a line (0.175 km)
    _, off = _isis_points(cam, back, uv + [0.0, 1.0])
    assert np.median(off) > 0.1


def test_wac_phase_and_local_angles_match_isis(wac):
    cam, back, uv = wac
    p, _ = _isis_points(cam, back, uv)
    k = cam.framelet_of_line(uv[:, 1])
    dt = cam.dt_of_framelet(k)
    c, _ = cam.state(dt)
    sun = cam.sun_me(dt)
    from pipeline.geometry.linescan import photometric_angles

    _, _, g = photometric_angles(p, c, sun)
    assert np.abs(g - back["phase"].ravel()).max() < 1e-4
    # 0.1 px across track turns the phase by 0.009 deg: the phase pins the samples to 1e-3 px
    _, _, g_off = cam.photometric_angles(uv + [0.1, 0.0])
    assert np.median(np.abs(g_off - back["phase"].ravel())) > 5e-3
    # local normals of ISIS's own surface (neighbouring pixels of one framelet): ISIS's
    # local incidence and emission come from the 100 m GLD100 facets, these from the pixel
    # grid, so they agree to the tenth of a degree, not better
    P = p.reshape(cam.height, cam.width, 3)
    N = np.full_like(P, np.nan)
    N[1:-1, 1:-1] = np.cross(P[1:-1, 2:] - P[1:-1, :-2], P[2:, 1:-1] - P[:-2, 1:-1])
    kk = k.reshape(cam.height, cam.width)
    same = np.zeros_like(kk, dtype=bool)
    same[1:-1] = kk[:-2] == kk[2:]
    N = N.reshape(-1, 3)
    N *= np.sign(np.sum(N * p, axis=1))[:, None]
    i, e, _ = photometric_angles(p, c, sun, normals=N)
    m = same.ravel() & np.isfinite(i)
    assert m.sum() > 5000
    assert np.median(np.abs(i - back["incidence"].ravel())[m]) < 0.2
    assert np.median(np.abs(e - back["emission"].ravel())[m]) < 0.2
    # the sphere's normals are 4-5 deg off: the backplane's angles are local ones
    i_s, e_s, _ = photometric_angles(p, c, sun)
    assert np.median(np.abs(e_s - back["emission"].ravel())) > 2.0


def test_wac_on_the_reduced_gld100_is_as_close_as_its_heights(wac, shared_data):
    from pipeline.geometry.dem import open_dem
    from pipeline.geometry.selenography import latlon_to_xyz

    cam, back, uv = wac
    dem = open_dem(shared_data / "dem" / "gld100_global_reduced.cub")
    X = cam.image_to_ground(uv, dem=dem)
    isis = latlon_to_xyz(back["lat"].ravel(), back["lon"].ravel(), 0.0)
    isis /= np.linalg.norm(isis, axis=1, keepdims=True)
    ours = X / np.linalg.norm(X, axis=1, keepdims=True)
    km = R_MOON_KM * np.linalg.norm(ours - isis, axis=1)
    assert np.median(km) < 0.25 and km.max() < 0.5  # 12.8 km DEM posts vs ISIS's 100 m


@pytest.mark.parametrize("band", range(5))
def test_wac_ground_to_image_round_trips_in_each_band(wac, band):
    cam, _, uv = wac
    k = cam.framelet_of_line(uv[:, 1])
    for parity, sel in (("odd", k % 2 == 1), ("even", k % 2 == 0)):
        got, ok = cam.ground_to_image(cam.image_to_ground(uv[sel], band=band), band=band,
                                      parity=parity)
        assert ok.all() and np.abs(got - uv[sel]).max() < 1e-8


def test_wac_framelet_pose_is_the_framelet_camera(wac):
    cam, _, _ = wac
    k = 7
    pose = cam.framelet_pose(k)
    c, inst = cam.state(cam.dt_of_framelet([k]))
    assert np.allclose(pose.center_km, c[0], atol=1e-9)
    det = cam.bands[0].detector
    look = det.look([det.boresight_sample], [det.boresight_line])[0]
    assert np.allclose(look, [0, 0, 1], atol=1e-12)
    assert np.allclose(pose.R[2], inst[0][2], atol=1e-12)  # boresight
    # a pixel of the framelet seen from the framelet's pose lies along +x for larger u
    X = cam.image_to_ground([[5.5, 14 * (k - 1) + 7.0], [15.5, 14 * (k - 1) + 7.0]])
    Xc = pose.transform(X)
    assert Xc[1, 0] / Xc[1, 2] > Xc[0, 0] / Xc[0, 2]
