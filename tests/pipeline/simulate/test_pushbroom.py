"""Simulated pushbroom strips: the orbit, the line time, and the truth of the corrections."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.selenography import R_MOON_KM
from pipeline.simulate.pushbroom import (
    PushbroomScene,
    navigation_camera,
    simulate_strip,
    strip_points,
)


def test_strip_orbit_and_square_pixels():
    scene = PushbroomScene(width=512, height=2048, altitude_km=50.0, lat_deg=20.0,
                           lon_deg=-40.0, heading_deg=30.0, seed=3)
    cam = simulate_strip(scene)
    c, _ = cam.state(cam.dt_of_line([0.0, 1024.0, 2048.0]))
    assert np.allclose(np.linalg.norm(c, axis=1), R_MOON_KM + 50.0, atol=1e-9)
    # the middle line's nadir is the scene's point, and the flight heads 30 deg east of north
    X = cam.image_to_ground([[256.0, 1024.0], [256.0, 1100.0]])
    lat = np.degrees(np.arcsin(X[0, 2] / np.linalg.norm(X[0])))
    lon = np.degrees(np.arctan2(X[0, 1], X[0, 0]))
    assert lat == pytest.approx(20.0, abs=1e-3) and lon == pytest.approx(-40.0, abs=1e-3)
    # square ground pixels at nadir: a line step = a sample step = altitude x pitch / focal
    gsd = 50.0 * 0.007 / 700.0
    P = cam.image_to_ground([[256.0, 1024.0], [257.0, 1024.0], [256.0, 1025.0]])
    assert np.linalg.norm(P[1] - P[0]) == pytest.approx(gsd, rel=1e-3)
    assert np.linalg.norm(P[2] - P[0]) == pytest.approx(gsd, rel=1e-3)


def test_navigation_errors_and_their_corrections():
    scene = PushbroomScene(width=512, height=2048, jitter_urad=0.0, seed=4)
    truth = simulate_strip(scene)
    X, uv = strip_points(truth, 50, seed=5)
    nav, pos, att = navigation_camera(scene, position_sigma_km=0.05, attitude_sigma_rad=2e-4,
                                      seed=6)
    wrong, ok = nav.ground_to_image(X)
    assert ok.all() and np.median(np.linalg.norm(wrong - uv, axis=1)) > 20.0
    fixed, ok = nav.with_corrections(pos, att).ground_to_image(X)
    assert ok.all() and np.abs(fixed - uv).max() < 1e-3


def test_jitter_moves_pixels_by_its_amplitude():
    quiet = simulate_strip(PushbroomScene(width=256, height=1024, jitter_urad=0.0, seed=1))
    shaky = simulate_strip(PushbroomScene(width=256, height=1024, jitter_urad=2.0, seed=1))
    X, uv = strip_points(quiet, 100, seed=2)
    got, ok = shaky.ground_to_image(X)
    d = np.abs(got - uv).max()
    # 2 sinusoids x 2 urad about each axis, f / pitch = 1e5 px/rad: up to ~0.4 px
    assert ok.all() and 0.05 < d < 0.6
