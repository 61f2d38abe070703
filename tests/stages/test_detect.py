"""Stage detect through the runner: the real Apollo frame, and bad input ending no_fix."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.core.config import load_settings
from pipeline.io.stagefiles import CRATER_COLUMNS as COLUMNS
from pipeline.run.runner import run_image
from stages.correct import Correct
from stages.detect import Detect

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "sample_images" / "AS15-M-0297.png"


def _settings(*overrides):
    return load_settings([], list(overrides), stage_configs={"correct": Correct.Config,
                                                              "detect": Detect.Config},
                         default_file=None)


def _rows(out: Path):
    path = next(out.glob("*/02_detect/v*/craters.csv"))
    with open(path) as fh:
        return list(csv.DictReader(fh)), path


def test_apollo_frame_craters_csv(tmp_path):
    res = run_image(SAMPLE, settings=_settings(), out_dir=tmp_path, stages=[Correct, Detect])
    assert [s.action for s in res.stages] == ["computed", "computed"]
    rows, path = _rows(tmp_path)
    assert list(rows[0].keys())[: len(COLUMNS)] == list(COLUMNS)
    assert len(rows) > 30
    u = np.array([float(r["u_px"]) for r in rows])
    uc = np.array([float(r["u_corr_px"]) for r in rows])
    d_px = np.array([float(r["diameter_px"]) for r in rows])
    d_km = np.array([float(r["diameter_km"]) for r in rows])
    conf = np.array([float(r["confidence"]) for r in rows])
    assert np.all((u >= 0) & (u <= 1012))
    # raw and corrected centres differ by the small correction of this frame only
    assert np.max(np.abs(u - uc)) < 3.0
    # about 0.176 km per px at the centre of this frame
    assert 0.15 < np.median(d_km / d_px) < 0.2
    assert np.all(np.diff(conf) <= 1e-9)  # best first
    assert (path.parent / "overlay.png").is_file()


@pytest.mark.parametrize("kind", ["blank", "saturated", "flat"])
def test_bad_image_ends_no_fix(tmp_path, kind):
    rng = np.random.default_rng(1)
    img = {"blank": np.full((1012, 1012), 120, np.uint8),
           "saturated": np.full((1012, 1012), 255, np.uint8),
           "flat": np.clip(120 + rng.normal(0, 2, (1012, 1012)), 0, 255).astype(np.uint8)}[kind]
    path = tmp_path / "AS15-M-0297.png"
    cv2.imwrite(str(path), img)
    shutil.copy(SAMPLE.with_suffix(".json"), tmp_path / "AS15-M-0297.json")
    res = run_image(path, settings=_settings(), out_dir=tmp_path / "out",
                    stages=[Correct, Detect])
    assert res.status == "no_fix"
    assert "no craters detected" in res.reason
    if kind == "saturated":  # the reason says why no pixel is left, not "all NaN"
        assert "image is saturated (100 % of the raw pixels at the maximum)" in res.reason
    rows, _ = _rows(tmp_path / "out")
    assert rows == []


def test_tiny_image_ends_no_fix_naming_its_size(tmp_path):
    path = tmp_path / "TINY.png"
    cv2.imwrite(str(path), (np.random.default_rng(2).random((8, 8)) * 255).astype(np.uint8))
    sidecar = {
        "schema": "selenofix.image/1", "image_id": "TINY", "time_utc": "2020-01-01T00:00:00Z",
        "camera": {"model": "pinhole", "width": 8, "height": 8, "fx": 50.0, "fy": 50.0,
                   "cx": 4.0, "cy": 4.0},
        "prior": {"frame": "MOON_ME", "position_km": [1850.0, 0.0, 0.0],
                  "position_sigma_km": 5.0, "attitude_sigma_deg": 1.0,
                  "cam_from_world_rotation": [[0, 1, 0], [0, 0, -1], [-1, 0, 0]]},
        "sun": {"frame": "MOON_ME", "direction": [1, 0, 0]}}
    path.with_suffix(".json").write_text(json.dumps(sidecar))
    res = run_image(path, settings=_settings(), out_dir=tmp_path / "out",
                    stages=[Correct, Detect])
    assert res.status == "no_fix"
    assert "image too small (8 x 8 px) for craters of 6 px and more" in res.reason


def test_oblique_simulated_frame_is_rectified(tmp_path):
    """A 45 deg off-nadir simulated frame: detection in the nadir view, results in raw px."""
    from bench.bench_detect import run_pipeline, sim_truth
    from pipeline.evaluate.detect_eval import score
    from pipeline.simulate.simulate import render_suite

    rows = render_suite("oblique", n=1, seed=1, out=tmp_path, overrides={"width": 384,
                                                                        "height": 384})
    res, uv, d, info, _ = run_pipeline(tmp_path / rows[0]["image"], tmp_path / "runs")
    assert info["rectified"] and info["tilt_deg"] > 20
    t_uv, t_d, x_uv, x_d, _, _ = sim_truth(tmp_path, rows[0]["image_id"])
    s = score(uv, d, t_uv, t_d, extra_uv=x_uv, extra_d=x_d)
    assert s["tp"] >= 10
    assert s["precision"] >= 0.8
    assert s["centre_err_px_median"] <= 1.0


def test_attitude_unknown_takes_the_sun_from_the_image(tmp_path):
    """A lost camera: the prior attitude is a random rotation with sigma 180 deg. correct
    skips the photometric angles and gives no Sun azimuth; detect finds it in the image
    (within 5 deg of the SPICE pose's) and detects as many craters as with the pose."""
    import json

    from scipy.spatial.transform import Rotation

    meta = json.loads(SAMPLE.with_suffix(".json").read_text())
    truth = json.loads(SAMPLE.with_name("AS15-M-0297.truth.json").read_text())
    meta["prior"]["cam_from_world_rotation"] = Rotation.from_rotvec(
        [0.3, -2.2, 1.1]).as_matrix().tolist()
    meta["prior"]["attitude_sigma_deg"] = 180.0
    meta["prior"]["position_km"] = truth["position_km"]
    (tmp_path / "lost.json").write_text(json.dumps(meta))
    shutil.copy(SAMPLE, tmp_path / "AS15-M-0297.png")
    res = run_image(tmp_path / "AS15-M-0297.png", meta_path=tmp_path / "lost.json",
                    settings=_settings(), out_dir=tmp_path / "out", stages=[Correct, Detect])
    assert res.status != "no_fix"
    cor = json.loads(next((tmp_path / "out").glob("*/01_correct/v*/mapping.json")).read_text())
    assert cor["attitude_known"] is False and cor["sun_azimuth_deg"] is None
    assert 15 < cor["sun_elevation_deg"] < 30  # at the sub-camera point (22 deg at the centre)
    det = json.loads(next((tmp_path / "out").glob("*/02_detect/v*/detect.json")).read_text())
    assert det["sun_azimuth_source"] == "image"
    assert abs((det["sun_azimuth_deg"] - 173.7 + 180) % 360 - 180) < 5
    assert det["n_detected"] > 300  # 399 with the pose's Sun
    rows, _ = _rows(tmp_path / "out")
    d_km = np.array([float(r["diameter_km"]) for r in rows])
    d_px = np.array([float(r["diameter_px"]) for r in rows])
    # the nadir GSD (km per px of the detection view; raw diameters differ by the correction)
    assert np.allclose(d_km / d_px, cor["gsd_km"], rtol=0.05)
    assert 0.15 < cor["gsd_km"] < 0.2


def test_detect_options_defaults_are_the_configs():
    """The section's defaults are the detector's (written once, in ``DetectOptions``); the
    largest diameter follows the corrected image's smaller side."""
    import dataclasses

    from pipeline.detect.crater_detection import DetectOptions

    cfg = Detect.Config()
    opts = cfg.options(shape=(1000, 800))
    assert opts.max_diameter_px == pytest.approx(0.8 * 800)
    assert dataclasses.replace(opts, max_diameter_px=None) == DetectOptions()
    from pipeline.run.registry import load_settings as shipped_settings

    assert shipped_settings().section("detect").options(shape=(1000, 800)) == opts
    for f in dataclasses.fields(DetectOptions):
        if f.name not in ("max_diameter_px", "confidence_weights"):
            assert getattr(cfg, f.name) == f.default, f.name


@pytest.mark.parametrize("setting, name, value", [
    ("min_diameter_px=8", "min_diameter_px", 8.0), ("n_rays=32", "n_rays", 32),
    ("vote_threshold=.inf", "vote_threshold", float("inf")),
    ("template_depth_ratios=[0.2, 0.08]", "template_depth_ratios", (0.2, 0.08)),
    ("min_confidence=0.7", "min_confidence", 0.7), ("fit_ellipse=false", "fit_ellipse", False),
    ("max_diameter_fraction=0.5", "max_diameter_px", 300.0),
])
def test_a_detect_override_reaches_the_options(setting, name, value):
    opts = _settings(f"detect.{setting}").section("detect").options(shape=(600, 900))
    assert getattr(opts, name) == value


def test_detector_honours_its_options():
    """The options reach the detector: a diameter cap and a confidence floor bound what it
    reports on a scene of craters up to 100 px."""
    from pipeline.detect.crater_detection import DetectOptions, detect_craters
    from pipeline.evaluate.crater_scene import crater_scene, random_craters

    rng = np.random.default_rng(11)
    cr = random_craters((400, 400), 40, min_diameter_px=8, max_diameter_px=100, rng=rng)
    img = crater_scene((400, 400), cr, sun_azimuth_deg=140.0, sun_elevation_deg=25.0,
                       roughness=0.4, noise=0.02, albedo_variation=0.05, seed=3)
    kw = dict(sun_azimuth_deg=140.0, sun_elevation_deg=25.0)
    every = detect_craters(img, **kw)
    assert every.diameter_px.max() > 40
    capped = detect_craters(img, options=DetectOptions(max_diameter_px=30.0), **kw)
    assert len(capped) and capped.diameter_px.max() < 30.0 * 1.5
    sure = detect_craters(img, options=DetectOptions(min_confidence=0.9), **kw)
    assert 0 < len(sure) < len(every) and sure.confidence.min() >= 0.9
