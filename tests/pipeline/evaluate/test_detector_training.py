"""The learned detector's training data: the held-out rules, the targets, the crops.

No torch and no rendering: the rules are checked on footprints computed from the views'
cameras, the targets on craters placed by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluate import detector_training as dt


def _grid(lon0, lon1, lat0, lat1, n=5):
    lon, lat = np.meshgrid(np.linspace(lon0, lon1, n), np.linspace(lat0, lat1, n))
    return lat.ravel(), lon.ravel()


@pytest.mark.parametrize("role", ["train", "tune", "validate"])
def test_no_role_may_see_the_held_out_boxes(role):
    for box in ((-60.0, -50.0, 0.0, 10.0), (5.0, 12.0, 20.0, 25.0), (140.0, 150.0, -20.0, -10.0)):
        lat, lon = _grid(box[0], box[1], box[2], box[3])
        assert "held-out" in dt.check_view_allowed(lat, lon, role=role)
    # longitudes given as 0..360 are the same places
    lat, lon = _grid(300.0, 310.0, 0.0, 10.0)
    assert "held-out" in dt.check_view_allowed(lat, lon, role=role)


def test_training_views_keep_off_the_validation_and_tuning_boxes():
    for box in (dt.VALIDATION_BOX, dt.TUNING_BOX):
        lat, lon = _grid(box[0] + 1, box[1] - 1, box[2] + 1, box[3] - 1)
        assert "validation/tuning" in dt.check_view_allowed(lat, lon, role="train")
    lat, lon = _grid(40.0, 50.0, 0.0, 10.0)
    assert dt.check_view_allowed(lat, lon, role="train") is None
    assert "leaves" in dt.check_view_allowed(lat, lon, role="validate")
    lat, lon = _grid(-150.0, -140.0, -30.0, -20.0)
    assert dt.check_view_allowed(lat, lon, role="validate") is None
    assert "validation box" in dt.check_view_allowed(lat, lon, role="tune")


@pytest.mark.parametrize("kind", ["sim", "wac"])
@pytest.mark.parametrize("role", ["train", "tune", "validate"])
def test_drawn_views_obey_the_rules_on_their_whole_footprint(kind, role):
    from pipeline.simulate import simulate as sim

    for i in range(3):
        scene, cfg = dt.sample_view(kind, role, i, seed=25, size_px=256)
        lat, lon = dt.view_footprint(sim.make_camera(cfg), sim.scene_pose(scene), step_px=4)
        assert len(lat) > 100
        assert dt.check_view_allowed(lat, lon, role=role) is None
        dt.assert_view_allowed(sim.make_camera(cfg), sim.scene_pose(scene), role=role)
    # the same draw twice
    assert dt.sample_view(kind, role, 1, seed=25, size_px=256) == \
        dt.sample_view(kind, role, 1, seed=25, size_px=256)


def test_a_forbidden_view_is_refused():
    from pipeline.simulate import simulate as sim

    cfg = sim.SimConfig(width=128, height=128, fov_deg=20.0)
    scene = sim.Scene(-10.0, -20.0, 300.0)    # near side, west of 10 E
    with pytest.raises(AssertionError, match="held-out"):
        dt.assert_view_allowed(sim.make_camera(cfg), sim.scene_pose(scene), role="train")


def test_level_targets_of_known_craters():
    uv = np.array([[20.3, 30.6], [60.0, 60.0], [100.0, 30.0], [30.0, 90.0]])
    d = np.array([12.0, 50.0, 100.0, 20.0])
    pos = np.array([True, True, True, False])
    t = dt.level_targets((120, 128), uv, d, pos)
    heat, logr, wh, wr = t
    # the band crater: its Gaussian peaks at the pixel holding the centre
    assert np.unravel_index(np.argmax(heat), heat.shape) == (30, 20)
    s = max(0.8, 0.08 * 6.0)
    assert heat[30, 20] == pytest.approx(math.exp(-0.5 * (0.2**2 + 0.1**2) / s**2), rel=1e-5)
    assert logr[30, 20] == pytest.approx(math.log(6.0)) and wr[30, 20] == 1.0
    # 50 px: ignored near its centre (the next level finds it); 100 px: background
    assert wh[60, 60] == 0.0 and heat[60, 60] == 0.0
    assert wh[30, 100] == 1.0 and heat[25:35, 95:105].max() == 0.0
    # a crater marked not positive (in shadow, unlabelled) is ignored whatever its size
    assert wh[90, 30] == 0.0 and heat[90, 30] == 0.0


def test_crops_are_seeded_and_shaped():
    rng = np.random.default_rng(0)
    x = rng.random((100, 90)).astype(np.float16)
    t = np.zeros((4, 100, 90), np.float16)
    t[2] = 1
    lev = [{"x": x, "m": np.ones((100, 90), bool), "t": t}]
    a = dt.Batcher(lev, crop_px=64, rng=np.random.default_rng(3)).batch(4)
    b = dt.Batcher(lev, crop_px=64, rng=np.random.default_rng(3)).batch(4)
    assert a[0].shape == (4, 1, 64, 64) and a[1].shape == (4, 4, 64, 64)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    # a crop larger than the level: the padding carries no weight
    small = [{"x": x[:40, :40], "m": np.ones((40, 40), bool), "t": t[:, :40, :40]}]
    _, tt = dt.Batcher(small, crop_px=64, rng=np.random.default_rng(1), augment=False).batch(1)
    assert tt[0, 2].sum() == 40 * 40
