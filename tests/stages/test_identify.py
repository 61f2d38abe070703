"""Stage identify on a synthetic scene: tracking and lost-in-space, matches.csv, debug.png."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from stages.identify import Identify
from tests.stages.fixture_scene import context, make_scene


def _matches(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_tracking_identifies_and_writes_files(tmp_path):
    sc = make_scene(tmp_path, seed=1)
    ctx = context(tmp_path, Identify, "identify")
    assert Identify().run(ctx) is None
    rows = _matches(ctx.out / "matches.csv")
    assert list(rows[0])[:3] == ["detection", "catalogue_id", "inlier"]
    ids = sc["cat"].column("id")
    truth = sc["truth"]
    inl = [r for r in rows if r["inlier"] == "1"]
    assert len(inl) >= 20
    right = sum(ids[truth[int(r["detection"])]] == r["catalogue_id"] for r in inl
                if truth[int(r["detection"])] >= 0)
    assert right >= len(inl) - 1
    summary = json.loads((ctx.out / "identify.json").read_text())
    assert summary["mode"] == "tracking"
    assert (ctx.out / "debug.png").stat().st_size > 1000


def test_lost_mode_is_chosen_and_works(tmp_path):
    sc = make_scene(tmp_path, seed=2, position_sigma_km=100.0, attitude_sigma_deg=180.0,
                    prior_offset_km=[80.0, -60.0, 40.0])
    ctx = context(tmp_path, Identify, "identify", debug_picture=False)
    assert Identify().run(ctx) is None
    summary = json.loads((ctx.out / "identify.json").read_text())
    assert summary["mode"] == "lost"
    rows = [r for r in _matches(ctx.out / "matches.csv") if r["inlier"] == "1"]
    ids = sc["cat"].column("id")
    right = sum(sc["truth"][int(r["detection"])] >= 0
                and ids[sc["truth"][int(r["detection"])]] == r["catalogue_id"] for r in rows)
    assert len(rows) >= 15 and right >= len(rows) - 1
    # the index was cached under OUT/_cache
    assert list((tmp_path / "OUT" / "_cache" / "triad_index").glob("v1-*.npz"))


def test_no_detections_is_no_fix(tmp_path):
    make_scene(tmp_path, seed=3)
    (tmp_path / "detect" / "craters.csv").write_text(
        "u_px,v_px,a_px,b_px,angle_deg,diameter_px,diameter_km,confidence\n")
    ctx = context(tmp_path, Identify, "identify", debug_picture=False)
    out = Identify().run(ctx)
    assert out is not None and out.status == "no_fix" and "detected" in out.reason


def test_bad_mode_is_a_config_error(tmp_path):
    from pipeline.errors import ConfigError

    make_scene(tmp_path, seed=3)
    ctx = context(tmp_path, Identify, "identify", mode="guess", debug_picture=False)
    with pytest.raises(ConfigError):
        Identify().run(ctx)
    assert np.isfinite(1.0)


def test_inlier_threshold_defaults_to_four_sigma():
    """``max_error_px`` unset: 4 x ``sigma_px``; set: itself."""
    from stages.identify import IdentifyConfig

    assert IdentifyConfig().inlier_px == 4.0
    assert IdentifyConfig(sigma_px=2.0).inlier_px == 8.0
    assert IdentifyConfig(sigma_px=2.0, max_error_px=5.0).inlier_px == 5.0


def test_tilt_search_refuses_too_few_inliers(tmp_path):
    """Lost-in-space with the tilt search and ``min_inliers`` < 8: a configuration error
    naming the key (random detections were identified with 6)."""
    from pipeline.errors import ConfigError

    make_scene(tmp_path, seed=2, position_sigma_km=100.0, attitude_sigma_deg=180.0,
               prior_offset_km=[80.0, -60.0, 40.0])
    ctx = context(tmp_path, Identify, "identify", debug_picture=False, min_inliers=6)
    with pytest.raises(ConfigError, match="min_inliers"):
        Identify().run(ctx)
    ctx = context(tmp_path, Identify, "identify", debug_picture=False, min_inliers=6,
                  lost_max_tilt_deg=0.0)
    out = Identify().run(ctx)  # nadir only: allowed, and runs
    assert out is None or out.status == "no_fix"


def test_noise_settings_must_be_valid(tmp_path):
    """``sigma_px`` <= 0 (the gates divide by it) or a negative ``match_sigma_rel``: a
    configuration error naming the key, before anything is written."""
    from pipeline.errors import ConfigError

    make_scene(tmp_path, seed=2)
    for bad in ({"sigma_px": 0.0}, {"match_sigma_rel": -0.01}):
        ctx = context(tmp_path, Identify, "identify", debug_picture=False, **bad)
        with pytest.raises(ConfigError, match=next(iter(bad))):
            Identify().run(ctx)
        assert not (ctx.out / "identify.json").exists()
