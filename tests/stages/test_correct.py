"""Stage correct through the runner: the real Apollo frame and a simulated distorted frame."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.config import load_settings
from pipeline.io.imageio import read_image
from pipeline.run.runner import run_image
from stages.correct import Correct

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "sample_images" / "AS15-M-0297.png"


def _settings(*overrides):
    return load_settings([], list(overrides), stage_configs={"correct": Correct.Config},
                         default_file=None)


def _stage_dir(out: Path, name: str = "01_correct") -> Path:
    return next(out.glob(f"*/{name}/v*"))


def test_apollo_frame_outputs(tmp_path):
    res = run_image(SAMPLE, settings=_settings(), out_dir=tmp_path, stages=[Correct])
    assert [s.name for s in res.stages] == ["correct"]
    d = _stage_dir(tmp_path)
    for f in ("corrected.tif", "mask.tif", "mapping.npz", "mapping.json", "debug.png",
              "manifest.json"):
        assert (d / f).is_file(), f
    img, _ = read_image(d / "corrected.tif")
    mask, _ = read_image(d / "mask.tif")
    assert img.shape == (1012, 1012) and mask.shape == img.shape
    meta = json.loads((d / "mapping.json").read_text())
    fit = meta["fiducials"]["fit"]
    assert fit["success"] and fit["n_used"] == 4 and fit["rms_px"] < 0.5
    # the fiducial marks are masked out, the rest is valid
    assert 0.9 < meta["valid_fraction"] < 1.0
    assert mask[5, 500] == 0 and mask[506, 506] == 1
    # the Sun comes from the left in this afternoon frame (local time 16 h), 20-25 deg high
    assert 150 < meta["sun_azimuth_deg"] % 360 < 200
    assert 18 < meta["sun_elevation_deg"] < 26
    assert 0.16 < meta["gsd_km"] < 0.19
    # the mapping goes back to raw pixels within the (small) distortion of this frame
    with np.load(d / "mapping.npz", allow_pickle=False) as z:
        assert np.abs(z["raw_u"] - z["grid_u"][None]).max() < 3.0
    assert meta["max_displacement_px"] < 3.0


def test_no_fiducials_and_no_photometry(tmp_path):
    res = run_image(SAMPLE, settings=_settings("correct.interior=none",
                                               "correct.photometry=none",
                                               "correct.contrast=global"),
                    out_dir=tmp_path, stages=[Correct])
    assert res.stages[0].action == "computed"
    meta = json.loads((_stage_dir(tmp_path) / "mapping.json").read_text())
    assert "fiducials" not in meta and meta["photometry"] == "none"


def test_kornia_backend_runs_the_stage(tmp_path):
    from pipeline.correct import correction_kornia as ck

    if not ck.available():
        pytest.skip("torch/kornia not installed (pip install selenofix[gpu])")
    # a small contrast scale keeps kornia's CPU Gaussian (kernel 8 sigma + 1) fast
    run_image(SAMPLE, settings=_settings("correct.contrast_sigma_px=8"), out_dir=tmp_path / "cv",
              stages=[Correct])
    run_image(SAMPLE, settings=_settings("correct.backend=kornia", "correct.device=cpu",
                                         "correct.contrast_sigma_px=8"),
              out_dir=tmp_path / "k", stages=[Correct])
    a, _ = read_image(_stage_dir(tmp_path / "cv") / "corrected.tif")
    b, _ = read_image(_stage_dir(tmp_path / "k") / "corrected.tif")
    assert np.max(np.abs(a - b)) < 0.02


def test_kornia_refuses_clahe(tmp_path):
    from pipeline.core.errors import InputError
    from pipeline.correct import correction_kornia as ck

    if not ck.available():
        pytest.skip("torch/kornia not installed (pip install selenofix[gpu])")
    with pytest.raises(InputError, match="kornia"):
        run_image(SAMPLE, settings=_settings("correct.backend=kornia", "correct.contrast=clahe"),
                  out_dir=tmp_path, stages=[Correct])
    assert list(tmp_path.iterdir()) == []  # refused before any output


def test_what_the_data_or_the_size_limit_cannot_do_is_refused_before_any_output(tmp_path):
    from pipeline.core.errors import ConfigError, InputError

    with pytest.raises(ConfigError, match="correct.hapke_band_nm: .*no WAC band 500 nm"):
        run_image(SAMPLE, settings=_settings("correct.photometry=hapke",
                                             "correct.hapke_band_nm=500"),
                  out_dir=tmp_path, stages=[Correct])
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match=r"the image is 1012 x 1012 px \(1 Mpx\), over "
                                         r"correct.max_megapixels \(0.5\)"):
        run_image(SAMPLE, settings=_settings("correct.max_megapixels=0.5"), out_dir=tmp_path,
                  stages=[Correct])
    assert list(tmp_path.iterdir()) == []


def test_a_cuda_device_that_torch_cannot_find_is_refused_before_any_output(tmp_path):
    from pipeline.core.errors import ConfigError
    from pipeline.correct import correction_kornia as ck

    if not ck.available() or ck.cuda_available():
        pytest.skip("needs torch/kornia on a machine without CUDA")
    with pytest.raises(ConfigError, match="correct.device=cuda, but torch finds no CUDA"):
        run_image(SAMPLE, settings=_settings("correct.backend=kornia", "correct.device=cuda"),
                  out_dir=tmp_path, stages=[Correct])
    assert list(tmp_path.iterdir()) == []


def test_image_and_camera_size_must_agree(tmp_path):
    from pipeline.core.errors import InputError

    img = tmp_path / "AS15-M-0297.png"
    import cv2

    cv2.imwrite(str(img), np.zeros((100, 100), np.uint8))
    shutil.copy(SAMPLE.with_suffix(".json"), tmp_path / "AS15-M-0297.json")
    with pytest.raises(InputError, match="camera"):
        run_image(img, settings=_settings(), out_dir=tmp_path / "out", stages=[Correct])


def test_the_projection_of_one_camera_is_computed_once(tmp_path):
    """A second image of the same camera block and size reuses the corrected grid's
    projection (the distortion inversion, 0.45 s of a 1 Mpx Apollo frame): the same maps to
    the bit; another camera block computes its own."""
    from pipeline.correct import frame as cf

    calls = []

    class Counting:
        def __init__(self, cam):
            self.cam = cam

        def project(self, rays):
            calls.append(len(rays))
            return self.cam.project(rays)

    from pipeline.geometry.camera import camera_from_sidecar

    block = json.loads(SAMPLE.with_suffix(".json").read_text())["camera"]
    cam = Counting(camera_from_sidecar(block))
    rays = np.random.default_rng(0).normal(size=(50, 3)) * [0.3, 0.3, 0] + [0, 0, 1]
    cf.clear_projection_cache()
    first = cf.reusing_projection(cam, block, (1012, 1012))(rays)
    again = cf.reusing_projection(cam, dict(block), (1012, 1012))(rays)
    assert again is first and len(calls) == 1 and not first.flags.writeable
    other = {**block, "fx": block["fx"] * 1.01}
    cf.reusing_projection(cam, other, (1012, 1012))(rays)
    cf.reusing_projection(cam, block, (1000, 1012))(rays)
    assert len(calls) == 3
    # through the stage: two images of one camera, identical maps
    cf.clear_projection_cache()
    out = [tmp_path / "a", tmp_path / "b"]
    for o in out:
        run_image(SAMPLE, settings=_settings(), out_dir=o, stages=[Correct])
    maps = [np.load(_stage_dir(o) / "mapping.npz", allow_pickle=False) for o in out]
    for k in ("raw_u", "raw_v"):
        np.testing.assert_array_equal(maps[0][k], maps[1][k])


def test_the_body_radius_reaches_the_photometric_geometry_and_the_gsd(tmp_path):
    """``--set body.radius_km=...``: the GSD and the Sun's elevation in mapping.json are those
    of that sphere (computed here directly), not of the default one."""
    from pipeline.core.config import R_MOON_KM
    from pipeline.geometry.camera import FrameCamera, Pose, ground_sample_distance_km

    radius = R_MOON_KM + 5.0
    run_image(SAMPLE, settings=_settings(f"body.radius_km={radius}"), out_dir=tmp_path / "r",
              stages=[Correct])
    run_image(SAMPLE, settings=_settings(), out_dir=tmp_path / "d", stages=[Correct])
    meta = json.loads((_stage_dir(tmp_path / "r") / "mapping.json").read_text())
    default = json.loads((_stage_dir(tmp_path / "d") / "mapping.json").read_text())
    prior = json.loads(SAMPLE.with_suffix(".json").read_text())["prior"]
    rot = np.asarray(prior["cam_from_world_rotation"])
    pose = Pose(rot, -rot @ np.asarray(prior["position_km"]))
    c = meta["corrected_camera"]
    ideal = FrameCamera(c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"])
    assert meta["gsd_km"] == pytest.approx(ground_sample_distance_km(ideal, pose,
                                                                     radius_km=radius))
    assert meta["gsd_km"] < default["gsd_km"] * (1 - 1e-3)  # 5 km closer to the ground
    assert meta["incidence_deg_centre"] != default["incidence_deg_centre"]


def test_a_layout_whose_marks_have_no_outline_is_refused_before_any_output(tmp_path):
    from pipeline.core.errors import InputError

    layout = tmp_path / "layout.json"
    layout.write_text(json.dumps({"marks": [{"x": 1}] * 3, "scan_pitch_mm": 0.005,
                                  "scan_size_px": 22900}))
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"layout.json: unreadable fiducial layout \('polygon_mm'"):
        run_image(SAMPLE, settings=_settings(f"correct.fiducial_layout={layout}"), out_dir=out,
                  stages=[Correct])
    assert not out.exists() or list(out.iterdir()) == []
