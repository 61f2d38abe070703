"""Stage identify on a synthetic scene: tracking and lost-in-space, matches.csv, debug.png."""

from __future__ import annotations

import csv
import json
import re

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
    # the picture: the image's size, a green x (matched) at each inlier's detection
    from pipeline.io.imageio import read_image
    from pipeline.io.stagefiles import read_craters

    pic, info = read_image(ctx.out / "debug.png", band=2)
    img, _ = read_image(ctx.image_path)
    assert pic.shape == img.shape and info["count"] == 3
    red, _ = read_image(ctx.out / "debug.png", band=1)
    blue, _ = read_image(ctx.out / "debug.png", band=3)
    green = (pic > 200) & (red < 60) & (blue < 60)
    det, _ = read_craters(ctx.inputs["detect"] / "craters.csv")
    near = [green[max(0, int(v) - 3):int(v) + 4, max(0, int(u) - 3):int(u) + 4].any()
            for u, v in det[[int(r["detection"]) for r in inl]]]
    assert np.mean(near) >= 0.9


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


def test_index_settings_that_select_no_triads_are_a_config_error(tmp_path):
    from pipeline.core.errors import ConfigError

    make_scene(tmp_path, seed=2, position_sigma_km=100.0, attitude_sigma_deg=180.0,
               prior_offset_km=[80.0, -60.0, 40.0])
    ctx = context(tmp_path, Identify, "identify", debug_picture=False, index_d_min_km=1e4,
                  index_d_max_km=1e5)
    with pytest.raises(ConfigError, match=r"identify.index_\*: 0 craters of 10000-100000 km"):
        Identify().run(ctx)
    assert not (tmp_path / "OUT" / "_cache" / "triad_index").exists() or not list(
        (tmp_path / "OUT" / "_cache" / "triad_index").glob("*.npz"))


def test_no_detections_is_no_fix(tmp_path):
    make_scene(tmp_path, seed=3)
    (tmp_path / "detect" / "craters.csv").write_text(
        "u_px,v_px,a_px,b_px,angle_deg,diameter_px,diameter_km,confidence\n")
    ctx = context(tmp_path, Identify, "identify", debug_picture=False)
    out = Identify().run(ctx)
    assert out is not None and out.status == "no_fix" and "detected" in out.reason


def test_bad_mode_is_a_config_error():
    from pipeline.core.config import load_settings
    from pipeline.core.errors import ConfigError

    message = "key 'identify.mode' must be 'auto' | 'tracking' | 'lost', got 'guess'"
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_settings([], ["identify.mode=guess"], stage_configs={"identify": Identify.Config},
                      default_file=None)


def test_inlier_threshold_defaults_to_four_gate_sigmas():
    """``max_error_px`` unset: 4 x ``gate_sigma_px``; set: itself."""
    from stages.identify import IdentifyConfig

    assert IdentifyConfig().options().match.inlier_px == 4.0
    assert IdentifyConfig(gate_sigma_px=2.0).options().match.inlier_px == 8.0
    assert IdentifyConfig(gate_sigma_px=2.0, max_error_px=5.0).options().match.inlier_px == 5.0


def test_config_defaults_are_the_options_defaults():
    """The section's defaults, the shipped configs/default.yaml and the options classes agree:
    a default is written in the options only."""
    from pipeline.identify.options import IdentifyOptions
    from pipeline.identify.triad_index import IndexParams
    from pipeline.run.registry import load_settings
    from stages.identify import IdentifyConfig

    assert IdentifyConfig().options() == IdentifyOptions()
    assert load_settings().section("identify").options() == IdentifyOptions()
    assert IdentifyConfig().index_params() == IndexParams()
    # every field of every options object is set by the section or left at its default
    opts = IdentifyOptions()
    assert opts.match.min_inliers == 8 and opts.lost.n_det_max == 100


@pytest.mark.parametrize("setting, where, value", [
    ("gate_sigma_px=1.5", ("match", "gate_sigma_px"), 1.5),
    ("max_error_px=5.0", ("match", "max_error_px"), 5.0),
    ("match_sigma_rel=0.05", ("match", "match_sigma_rel"), 0.05),
    ("min_inliers=10", ("match", "min_inliers"), 10),
    ("method=opencv-ransac", ("match", "method"), "opencv-ransac"),
    ("seed=7", ("match", "seed"), 7),
    ("rim_centre_correction=false", ("match", "rim_centre"), False),
    ("gate_alpha=0.001", ("tracking", "gate_alpha"), 0.001),
    ("size_sigma=0.3", ("tracking", "size_sigma"), 0.3),
    ("size_gate_sigma=4.0", ("tracking", "size_gate_sigma"), 4.0),
    ("lost_n_det_max=60", ("lost", "n_det_max"), 60),
    ("lost_neighbours=0", ("lost", "neighbours"), 0),
    ("lost_max_tilt_deg=12.0", ("lost", "max_tilt_deg"), 12.0),
    ("lost_tilt_step_deg=4.0", ("lost", "tilt_step_deg"), 4.0),
    ("lost_ratio_tol=0.02", ("lost", "ratio_tol"), 0.02),
    ("lost_size_log_tol=0.5", ("lost", "size_log_tol"), 0.5),
    ("lost_max_hypotheses=100", ("lost", "max_hypotheses"), 100),
    ("lost_verify_px=5.0", ("lost", "verify_px"), 5.0),
    ("lost_nadir_tol_km=20.0", ("lost", "nadir_tol_km"), 20.0),
    ("lost_n_det_first=30", ("lost", "n_det_first"), 30),
    ("mode=lost", ("mode",), "lost"),
    ("max_shift_fraction=0.3", ("max_shift_fraction",), 0.3),
    ("min_diameter_km=2.0", ("min_diameter_km",), 2.0),
])
def test_a_config_override_reaches_the_options(setting, where, value):
    """``--set identify.KEY=VALUE`` changes that option, and only it."""
    import dataclasses

    from pipeline.identify.options import IdentifyOptions
    from pipeline.run.registry import load_settings

    opts = load_settings(overrides=[f"identify.{setting}"]).section("identify").options()
    part = opts
    for name in where[:-1]:
        part = getattr(part, name)
    assert getattr(part, where[-1]) == value
    default = IdentifyOptions()
    if len(where) == 1:
        expected = dataclasses.replace(default, **{where[0]: value})
    else:
        sub = dataclasses.replace(getattr(default, where[0]), **{where[1]: value})
        expected = dataclasses.replace(default, **{where[0]: sub})
    assert opts == expected


def test_the_old_noise_key_names_the_new_one(tmp_path):
    """``identify.sigma_px`` (the gates' scale, now ``gate_sigma_px``): one line naming the
    new key, from a config file and from --set."""
    from pipeline.core.errors import ConfigError
    from pipeline.run.registry import load_settings

    cfg = tmp_path / "old.yaml"
    cfg.write_text("identify:\n  sigma_px: 1.5\n")
    with pytest.raises(ConfigError, match=r"'identify.sigma_px' is now 'identify.gate_sigma_px'"
                       ) as exc:
        load_settings([cfg])
    assert "old.yaml" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(ConfigError, match=r"is now 'identify.gate_sigma_px'"):
        load_settings(overrides=["identify.sigma_px=1.5"])
    # the resect section's sigma_px (the measured detection noise) is its own key
    assert load_settings(overrides=["resect.sigma_px=0.6"]).section("resect").sigma_px == 0.6


def test_the_body_radius_reaches_the_mode_choice():
    """``body.radius_km`` is the radius of the mode choice: the same prior over a sphere 90 km
    larger is 90 km lower, where its uncertainty shifts the scene too far for tracking."""
    import dataclasses

    from pipeline.geometry.selenography import R_MOON_KM
    from pipeline.identify.frame import frame_mode
    from pipeline.identify.options import IdentifyOptions

    K = np.array([[672.2, 0, 506], [0, 672.2, 506], [0, 0, 1]])
    C = np.array([R_MOON_KM + 110.0, 0.0, 0.0])
    kw = dict(width=1012, prior_C=C, position_sigma_km=12.0, attitude_sigma_deg=0.5)
    # 3 sigma shift f (12 / alt + 0.5 deg) against 0.25 x 1012 px: tracking at 110 km,
    # lost 20 km above a sphere 90 km larger
    assert frame_mode(IdentifyOptions(), K, **kw) == "tracking"
    assert frame_mode(IdentifyOptions(), K, radius_km=R_MOON_KM + 90.0, **kw) == "lost"
    assert frame_mode(dataclasses.replace(IdentifyOptions(), mode="tracking"), K,
                      radius_km=R_MOON_KM + 90.0, **kw) == "tracking"


def test_tilt_search_refuses_too_few_inliers(tmp_path):
    """Lost-in-space with the tilt search and ``min_inliers`` < 8: a configuration error
    naming the key (random detections were identified with 6)."""
    import csv

    from pipeline.core.errors import ConfigError

    scene = make_scene(tmp_path, seed=2, position_sigma_km=100.0, attitude_sigma_deg=180.0,
                       prior_offset_km=[80.0, -60.0, 40.0])
    ctx = context(tmp_path, Identify, "identify", debug_picture=False, min_inliers=6)
    with pytest.raises(ConfigError, match="min_inliers"):
        Identify().run(ctx)
    ctx = context(tmp_path, Identify, "identify", debug_picture=False, min_inliers=6,
                  lost_max_tilt_deg=0.0)
    # nadir only: allowed, and this nadir view is identified (21 matches, measured), each
    # inlier the crater the scene drew the detection from
    assert Identify().run(ctx) is None
    with open(ctx.out / "matches.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["inlier"] == "1"]
    ids = scene["cat"].column("id")
    assert len(rows) >= 15
    assert all(scene["truth"][int(r["detection"])] >= 0 for r in rows)
    assert all(r["catalogue_id"] == ids[scene["truth"][int(r["detection"])]] for r in rows)


def test_noise_settings_must_be_valid(tmp_path):
    """``gate_sigma_px`` <= 0 (the gates divide by it) or a negative ``match_sigma_rel``: a
    configuration error naming the key, before anything is written."""
    from pipeline.core.errors import ConfigError

    make_scene(tmp_path, seed=2)
    for bad in ({"gate_sigma_px": 0.0}, {"match_sigma_rel": -0.01}):
        ctx = context(tmp_path, Identify, "identify", debug_picture=False, **bad)
        with pytest.raises(ConfigError, match=next(iter(bad))):
            Identify().run(ctx)
        assert not (ctx.out / "identify.json").exists()


def test_tracking_footprint_follows_the_tilt():
    """The catalogue search reach of tracking mode: for a nadir view it is the nadir formula;
    tilted 30 deg, the far edge's ground point (cast at that attitude) lies within it, beyond
    the nadir reach (which would lose the far side of tilted frames)."""
    from scipy.spatial.transform import Rotation

    from pipeline.geometry.camera import footprint_reach_km
    from pipeline.geometry.selenography import R_MOON_KM

    C = np.array([R_MOON_KM + 100.0, 0.0, 0.0])
    K = np.array([[1000.0, 0, 500], [0, 1000.0, 500], [0, 0, 1]])
    nadir = np.array([[0.0, 1, 0], [0, 0, -1], [-1, 0, 0]])  # rows: camera x, y, z in ME
    half = np.arctan(np.hypot(1000, 1000) / 2 / 1000.0)
    flat = 100.0 * np.tan(half) * 1.5 + 5.0
    assert footprint_reach_km(C, K, 1000, 1000, extra_km=5.0) == pytest.approx(flat)
    # (on the sphere the corner rays land a little farther than on the flat formula)
    assert footprint_reach_km(C, K, 1000, 1000, extra_km=5.0,
                              cam_from_world=nadir) == pytest.approx(flat, rel=0.03)
    tilted = Rotation.from_euler("x", 30, degrees=True).as_matrix() @ nadir
    reach = footprint_reach_km(C, K, 1000, 1000, extra_km=5.0, cam_from_world=tilted)
    far = []
    for u, v in [(0, 0), (1000, 0), (0, 1000), (1000, 1000)]:
        d = tilted.T @ np.linalg.solve(K, [u, v, 1.0])
        d /= np.linalg.norm(d)
        b = d @ C
        t = -b - np.sqrt(b * b - (C @ C - R_MOON_KM**2))
        X = C + t * d
        far.append(R_MOON_KM * np.arccos(X @ C / (np.linalg.norm(X) * np.linalg.norm(C))))
    assert max(far) > flat
    assert reach == pytest.approx(1.5 * max(far) + 5.0, rel=0.05)
    # lost mode: the nadir view tilted as far as the query's tilt search
    assert footprint_reach_km(C, K, 1000, 1000, extra_km=5.0, tilt_deg=18.0) > flat


def test_craters_file_with_a_bad_row_is_named(tmp_path):
    from pipeline.core.errors import StageError
    from pipeline.io.stagefiles import read_craters

    p = tmp_path / "craters.csv"
    p.write_text("u_px,v_px,diameter_px,confidence\n10.5,20.5,12.0,0.9\n")
    uv, d = read_craters(p)
    assert uv.tolist() == [[10.5, 20.5]] and d.tolist() == [12.0]
    p.write_text("u_px,v_px,diameter_px\n10.5,oops,12.0\n")
    with pytest.raises(StageError, match="craters.csv: a row without numbers"):
        read_craters(p)
    p.write_text("u_px,v_px\n10.5,20.5\n")
    with pytest.raises(StageError, match="needs the columns"):
        read_craters(p)
    p.write_text("")
    assert read_craters(p)[0].shape == (0, 2)


def test_body_radius_setting_reaches_the_stage(tmp_path):
    """``--set body.radius_km=...`` reaches the stage's search: a sphere 50 km larger puts
    the same prior 50 km lower, whose footprint, and so the catalogue searched, is smaller;
    the default radius gives the default search."""
    import dataclasses

    from pipeline.geometry.selenography import R_MOON_KM
    from pipeline.run.registry import load_settings

    make_scene(tmp_path, seed=1)
    near = {}
    for radius in (R_MOON_KM, R_MOON_KM + 50.0):
        ctx = context(tmp_path, Identify, "identify", debug_picture=False, mode="tracking")
        ctx = dataclasses.replace(ctx, settings=load_settings(
            overrides=[f"body.radius_km={radius}"]))
        Identify().run(ctx)
        near[radius] = json.loads((ctx.out / "identify.json").read_text())["n_catalogue_near"]
    ctx = context(tmp_path, Identify, "identify", debug_picture=False, mode="tracking")
    Identify().run(ctx)
    assert json.loads((ctx.out / "identify.json").read_text())["n_catalogue_near"] == \
        near[R_MOON_KM]
    assert near[R_MOON_KM + 50.0] < 0.8 * near[R_MOON_KM]
