"""pipeline.correct.frame on synthetic frames with known answers: a nadir pinhole over 0N 0E."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.core.config import R_MOON_KM
from pipeline.correct import frame as cf
from pipeline.geometry.camera import FrameCamera, Pose
from stages.correct import CorrectConfig

W = H = 96
FX = 120.0
ALT_KM = 100.0
#: cam_from_world of a camera over 0N 0E looking down: image +u east (+y), +v south (-z)
NADIR = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def _pose(radius_km: float = R_MOON_KM) -> Pose:
    centre = np.array([radius_km + ALT_KM, 0.0, 0.0])
    return Pose(NADIR, -NADIR @ centre)


def _sun(elevation_deg: float) -> np.ndarray:
    e = np.radians(elevation_deg)
    return np.array([np.sin(e), np.cos(e), 0.0])  # from the east, elevation e at 0N 0E


def _options(**changes) -> cf.CorrectOptions:
    return dataclasses.replace(CorrectConfig().options(), **changes)


def _raw() -> np.ndarray:
    return np.random.default_rng(3).uniform(20, 200, (H, W)).astype(np.uint8)


def test_the_config_builds_every_option_with_its_own_values():
    cfg = CorrectConfig(border_px=7.0, contrast="none", reference_angles_deg=(10.0, 5.0, 15.0))
    opts = cfg.options()
    for f in dataclasses.fields(cf.CorrectOptions):
        assert getattr(opts, f.name) == getattr(cfg, f.name), f.name
    assert opts.border_px == 7.0 and opts.contrast == "none"


def test_an_ideal_camera_with_nothing_to_correct_returns_the_raw_image():
    raw = _raw()
    cam = FrameCamera(W, H, FX, FX, W / 2, H / 2)
    res = cf.correct_frame(raw, cam, pose=_pose(), sun_direction=_sun(30.0),
                           attitude_sigma_deg=1.0,
                           options=_options(photometry="none", contrast="none", border_px=0.0))
    # every pixel but the last row and column (no neighbour to interpolate with) is valid
    assert res.valid[:-1, :-1].all() and res.warnings == []
    np.testing.assert_allclose(res.image[res.valid], raw[res.valid], atol=1e-3)
    assert res.max_displacement_px < 1e-3 and res.fit is None
    # the Sun from the east lies towards +u; its elevation at the centre's ground point
    assert res.sun_azimuth_deg == pytest.approx(0.0, abs=1e-6)
    assert res.sun_elevation_deg == pytest.approx(30.0, abs=1e-6)
    assert res.gsd_km == pytest.approx(ALT_KM / FX, rel=1e-4)
    # photometric angles at the centre: incidence 60 deg, emission 0
    assert res.centre_angle_deg(res.incidence_deg) == pytest.approx(60.0, abs=0.1)
    assert res.centre_angle_deg(res.emission_deg) == pytest.approx(0.0, abs=0.6)


def test_the_radius_given_is_the_sphere_the_geometry_uses():
    """The same camera 100 km above a sphere 50 km larger: the GSD and the photometric
    geometry of that sphere (the default radius would give a 150 km altitude)."""
    cam = FrameCamera(W, H, FX, FX, W / 2, H / 2)
    big = R_MOON_KM + 50.0
    res = cf.correct_frame(_raw(), cam, pose=_pose(big), sun_direction=_sun(30.0),
                           attitude_sigma_deg=1.0, options=_options(), radius_km=big)
    assert res.gsd_km == pytest.approx(ALT_KM / FX, rel=1e-4)
    lost = cf.correct_frame(_raw(), cam, pose=_pose(big), sun_direction=_sun(30.0),
                            attitude_sigma_deg=1.0, options=_options(max_attitude_sigma_deg=0.5),
                            radius_km=big)
    assert lost.gsd_km == pytest.approx(ALT_KM / FX, rel=1e-12)


def test_an_unknown_attitude_gives_no_angles_and_the_sub_camera_sun():
    cam = FrameCamera(W, H, FX, FX, W / 2, H / 2)
    res = cf.correct_frame(_raw(), cam, pose=_pose(), sun_direction=_sun(25.0),
                           attitude_sigma_deg=20.0, options=_options())
    assert not res.attitude_known and res.incidence_deg is None
    assert res.centre_angle_deg(res.incidence_deg) is None
    assert np.isnan(res.sun_azimuth_deg)
    assert res.sun_elevation_deg == pytest.approx(25.0, abs=1e-9)
    assert res.gsd_km == pytest.approx(ALT_KM / FX, rel=1e-12)
    assert any("attitude unknown (prior sigma 20 deg > 10)" in w for w in res.warnings)


def test_a_camera_that_misses_the_moon_says_so():
    cam = FrameCamera(W, H, FX, FX, W / 2, H / 2)
    up = np.diag([-1.0, 1.0, -1.0]) @ NADIR  # turned about the image's v axis: looking up
    away = Pose(up, -up @ np.array([R_MOON_KM + ALT_KM, 0.0, 0.0]))
    res = cf.correct_frame(_raw(), cam, pose=away, sun_direction=_sun(30.0),
                           attitude_sigma_deg=1.0, options=_options(photometry="none"))
    assert np.isnan(res.gsd_km) and np.isnan(res.sun_elevation_deg)
    assert "the image centre's ray misses the Moon (prior pose)" in res.warnings


def test_known_marks_and_saturated_pixels_are_invalid():
    raw = _raw()
    raw[:, :60] = 255
    cam = FrameCamera(W, H, FX, FX, W / 2, H / 2)
    marks = cf.known_marks_mask((H, W), reseau_px=[[80.5, 40.5]], reseau_radius_px=4.0)
    assert marks[40, 80] and not marks[40, 86] and 40 <= marks.sum() <= 60  # pi 4^2 = 50
    res = cf.correct_frame(raw, cam, pose=_pose(), sun_direction=_sun(30.0),
                           attitude_sigma_deg=1.0, options=_options(border_px=0.0),
                           known_marks=marks, saturation=cf.saturation_dn("uint8", 8))
    assert not res.valid[:, :60].any() and not res.valid[40, 80] and res.valid[10, 90]
    assert (res.image[~res.valid] == 0).all()
    assert res.saturated_fraction == pytest.approx(60 / W)
    assert "62 % of the raw pixels are saturated (DN 255)" in res.warnings


def test_saturation_level_of_integer_and_float_images():
    assert cf.saturation_dn("uint8", 8) == 255.0
    assert cf.saturation_dn("uint16", 12) == 4095.0
    assert cf.saturation_dn("float32", 32) is None


def test_a_fiducial_layout_in_mm_lands_on_the_scan_pixels():
    square = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
    polys, nominal = cf.fiducial_layout_px([np.add(square, [10.0, -20.0]), square], 100.0,
                                           width=200, height=100)
    # 100 mm over 200 px: 0.5 mm per px, about the image centre (100, 50)
    np.testing.assert_allclose(nominal, [[120.0, 10.0], [100.0, 50.0]])
    np.testing.assert_allclose(polys[1][0], [98.0, 48.0])


def test_fiducials_are_fitted_on_full_square_apollo_scans_only():
    cam = FrameCamera(W, H, FX, FX, W / 2, H / 2)
    assert not cf.uses_fiducials("none", cam, {})
    assert cf.uses_fiducials("fiducials", cam, {})
    assert not cf.uses_fiducials("auto", cam, {})  # not an Apollo Metric camera


def test_the_projection_is_reused_for_the_same_camera_block_only():
    calls = []

    class Camera:
        def project(self, rays):
            calls.append(1)
            return rays[:, :2]

    rays = np.ones((4, 3))
    cf.clear_projection_cache()
    first = cf.reusing_projection(Camera(), {"fx": 1}, (4, 4))(rays)
    assert cf.reusing_projection(Camera(), {"fx": 1}, (4, 4))(rays) is first
    cf.reusing_projection(Camera(), {"fx": 2}, (4, 4))(rays)
    cf.clear_projection_cache()
    cf.reusing_projection(Camera(), {"fx": 2}, (4, 4))(rays)
    assert len(calls) == 3 and not first.flags.writeable
