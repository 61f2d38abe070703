"""Tests of pipeline.resect.noise: the noise model's formulas against hand-computed values."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from pipeline.resect.noise import (
    NoiseModel,
    catalogue_sigmas,
    detection_sigmas,
    rim_plane_points,
)


def test_detection_sigma_is_the_floor_and_the_diameter_share_in_quadrature():
    model = NoiseModel(sigma_px=0.6, sigma_rel=0.02, sigma_border_rel=0.0)
    d = np.array([0.0, 30.0, 80.0])
    np.testing.assert_allclose(detection_sigmas(d, model=model),
                               [0.6, np.hypot(0.6, 0.6), np.hypot(0.6, 1.6)], rtol=1e-15)


def test_detection_sigma_grows_only_within_its_radii_of_the_border():
    model = NoiseModel(sigma_px=1.0, sigma_rel=0.0, sigma_border_rel=0.5, sigma_border_radii=3.0)
    d = np.full(3, 20.0)  # radius 10 px
    # centres 0, 20 (2 radii) and 30 px (3 radii) from the left edge of a 200 x 200 image
    uv = np.array([[0.0, 100.0], [20.0, 100.0], [30.0, 100.0]])
    got = detection_sigmas(d, uv_px=uv, width=200, height=200, model=model)
    np.testing.assert_allclose(got, [1 + 0.5 * 9, 1 + 0.5 * 1, 1.0], rtol=1e-15)
    # without the centres the border term is left out
    np.testing.assert_allclose(detection_sigmas(d, model=model), 1.0)
    with pytest.raises(ValueError, match="uv_px must be"):
        detection_sigmas(d, uv_px=uv[:2], width=200, height=200, model=model)


def test_catalogue_sigmas_floor_share_and_saturation():
    model = NoiseModel(cat_sigma_km=0.05, cat_sigma_xy_rel=0.03, cat_sigma_h_floor_km=0.2,
                       cat_sigma_h_rel=0.035, cat_sigma_h_max_km=1.1)
    s_xy, s_h = catalogue_sigmas(np.array([0.0, 10.0, 100.0]), model=model)
    np.testing.assert_allclose(s_xy, [0.05, np.hypot(0.05, 0.3), np.hypot(0.05, 3.0)])
    # 100 km: 3.5 km saturates at 1.1 km
    np.testing.assert_allclose(s_h, [0.2, np.hypot(0.2, 0.35), np.hypot(0.2, 1.1)])


def test_rim_plane_points_move_radially_by_the_capped_rim_height():
    model = NoiseModel(cat_rim_height_rel=0.03, cat_rim_height_max_km=1.5)
    rng = np.random.default_rng(3)
    X = rng.normal(size=(4, 3))
    X *= 1737.4 / np.linalg.norm(X, axis=1, keepdims=True)
    D = np.array([1.0, 10.0, 50.0, 200.0])
    Y = rim_plane_points(X, D, model=model)
    np.testing.assert_allclose(np.linalg.norm(Y, axis=1) - 1737.4, [0.03, 0.3, 1.5, 1.5],
                               atol=1e-9)
    np.testing.assert_allclose(np.cross(X, Y), 0.0, atol=1e-9)  # along the radius


def test_model_from_a_section_or_its_mapping_takes_the_fields_it_names():
    section = SimpleNamespace(sigma_px=0.7, cat_sigma_km=0.1, method="pycolmap")
    assert NoiseModel.from_config(section) == NoiseModel(sigma_px=0.7, cat_sigma_km=0.1)
    assert NoiseModel.from_config({"sigma_rel": 0.02, "seed": 3}) == NoiseModel(sigma_rel=0.02)
    assert NoiseModel.from_config({}) == NoiseModel()
