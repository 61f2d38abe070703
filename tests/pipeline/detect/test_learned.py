"""The learned crater detector: post-processing, the ONNX network, tiling, the shipped model.

Oracles: heatmaps drawn with known sub-pixel centres and radii; the torch network the ONNX
file was exported from (skipped without torch); the whole image against its tiles; a frame
of the simulator (a seed and place no training view used) with its exact truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.detect import learned
from pipeline.detect.learned import (
    MODEL_PATH,
    CraterNet,
    detect_craters_learned,
    heatmap_peaks,
    infer_tiled,
    normalise_image,
    pyramid_levels,
    reduce_level,
    suppress_duplicates,
)

CRATERS = [(20.3, 30.7, 4.5), (60.8, 15.2, 9.0), (45.5, 70.1, 12.25), (90.05, 88.9, 6.0)]


def _maps(shape, craters, *, sigma=1.2, amplitude=None):
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    heat = np.zeros(shape, np.float32)
    logr = np.zeros(shape, np.float32)
    amplitude = np.ones(len(craters)) if amplitude is None else amplitude
    for (u, v, r), a in zip(craters, amplitude, strict=True):
        g = a * np.exp(-0.5 * ((xx - u) ** 2 + (yy - v) ** 2) / sigma**2)
        take = g > heat
        heat[take] = g[take]
        logr[take] = math.log(r)
    return heat, logr


def test_heatmap_peaks_recover_known_centres_and_radii():
    heat, logr = _maps((100, 110), CRATERS)
    u, v, r, s = heatmap_peaks(heat, logr, threshold=0.5)
    assert len(u) == len(CRATERS)
    for cu, cv, cr in CRATERS:
        k = np.argmin(np.hypot(u - cu, v - cv))
        assert abs(u[k] - cu) < 0.08 and abs(v[k] - cv) < 0.08   # parabola on a Gaussian
        assert r[k] == pytest.approx(cr, rel=1e-5)
        assert 0.5 < s[k] <= 1.0


def test_heatmap_peaks_threshold_and_valid_mask():
    heat, logr = _maps((100, 110), CRATERS, amplitude=[0.4, 1, 1, 1])   # one weak crater
    u, _, _, _ = heatmap_peaks(heat, logr, threshold=0.5)
    assert len(u) == len(CRATERS) - 1
    valid = np.ones(heat.shape, bool)
    valid[:, 50:] = False
    u, _, _, _ = heatmap_peaks(heat, logr, threshold=0.3, valid=valid)
    assert np.all(u < 50) and len(u) == 2


def test_suppress_duplicates_keeps_the_best_of_each_crater():
    u = np.array([10.0, 11.0, 40.0, 40.5, 40.0])
    v = np.array([10.0, 10.0, 40.0, 40.0, 40.0])
    r = np.array([5.0, 5.5, 6.0, 6.2, 20.0])     # the last: a larger crater, same centre
    s = np.array([0.6, 0.9, 0.7, 0.5, 0.8])
    assert suppress_duplicates(u, v, r, s).tolist() == [1, 4, 2]


def test_reduce_level_and_levels():
    img = np.arange(64, dtype=np.float32).reshape(8, 8)
    x1, m1 = reduce_level(img, np.ones_like(img, bool), 1)
    assert x1.shape == (4, 4) and m1.all()
    assert x1[0, 0] == pytest.approx(np.mean([0, 1, 8, 9]))
    mask = np.ones_like(img, bool)
    mask[0, 0] = False
    x1, _ = reduce_level(img, mask, 1)
    assert x1[0, 0] == pytest.approx(np.mean([1, 8, 9]))
    assert pyramid_levels(6, 40, shape=(1024, 1024)) == [0]
    assert pyramid_levels(6, 300, shape=(1024, 1024)) == [0, 1, 2, 3]
    assert pyramid_levels(40, 300, shape=(1024, 1024)) == [2, 3]   # skips what it cannot hold
    assert pyramid_levels(6, 300, shape=(100, 100)) == [0, 1]      # levels under 32 px dropped


def test_normalise_image_is_scale_free_and_zero_outside_the_mask():
    rng = np.random.default_rng(1)
    img = rng.normal(size=(64, 80)).astype(np.float32)
    mask = np.ones(img.shape, bool)
    mask[:, :10] = False
    a = normalise_image(img, mask)
    b = normalise_image(3.0 * img + 7.0, mask)
    assert np.allclose(a, b, atol=1e-4)
    assert np.all(a[:, :10] == 0)
    assert 0.5 < float(np.std(a[:, 10:])) < 1.5


@pytest.fixture(scope="module")
def net():
    return CraterNet(MODEL_PATH)


def test_shipped_model_files_and_card():
    card = learned.model_info()
    assert MODEL_PATH.stat().st_size < 10e6
    assert 0.05 <= card["threshold"] <= 0.95
    assert card["onnx_vs_torch_max_abs"] < 1e-4
    assert "train_detector.py" in card["command"] and card["seed"] == card["config"]["seed"]


def test_onnx_matches_torch(net):
    torch = pytest.importorskip("torch")
    from pipeline.evaluate.detector_training import build_unet, exported_module

    card = learned.model_info()
    model = build_unet(tuple(card["config"]["channels"]))
    model.load_state_dict(torch.load(MODEL_PATH.with_suffix(".pt"), weights_only=True))
    x = normalise_image(np.random.default_rng(2).normal(size=(96, 120)).astype(np.float32))
    with torch.no_grad():
        ref = exported_module(model)(torch.from_numpy(x)[None, None]).numpy()[0]
    assert np.abs(net(x) - ref).max() < 1e-4


def test_onnxruntime_backend_agrees_with_opencv(net):
    pytest.importorskip("onnxruntime")
    x = normalise_image(np.random.default_rng(3).normal(size=(64, 72)).astype(np.float32))
    assert np.abs(CraterNet(MODEL_PATH, backend="onnxruntime")(x) - net(x)).max() < 1e-4


def test_tiles_give_the_whole_image(net):
    rng = np.random.default_rng(4)
    img = normalise_image(rng.normal(size=(203, 170)).astype(np.float32))
    whole = infer_tiled(net, img, tile_px=512, margin_px=64)      # one tile
    tiled = infer_tiled(net, img, tile_px=64, margin_px=64)       # 4 x 3 tiles
    assert whole.shape == (2, 203, 170)
    assert np.abs(whole - tiled).max() < 1e-4


def test_bad_input_is_refused(net):
    with pytest.raises(ValueError, match="2-D"):
        detect_craters_learned(np.zeros((4, 4, 3)), net=net)
    with pytest.raises(ValueError, match="multiples"):
        infer_tiled(net, np.zeros((20, 20), np.float32), tile_px=60)
    assert len(detect_craters_learned(np.full((64, 64), np.nan), net=net)) == 0


def _truth(r):
    """Centres and diameters (px) of the craters drawn in a rendering: the visible catalogue
    craters and the hidden ones."""
    cat = [c for c in r.craters if c["visible"]]
    t_uv = np.array([[c["u_px"], c["v_px"]] for c in cat] +
                    [[h["u_px"], h["v_px"]] for h in r.hidden]).reshape(-1, 2)
    t_d = np.array([c["diameter_px"] for c in cat] + [h["diameter_px"] for h in r.hidden])
    return t_uv, t_d


@pytest.fixture(scope="module")
def frame():
    """A 256 px simulated frame at 60 m/px, west of 10 E (no training view came near)."""
    from pipeline.simulate import simulate as sim

    cfg = sim.SimConfig(width=256, height=256, fov_deg=40.0, distractor_n1_per_km2=0.05)
    scene = sim.Scene(-30.0, -20.0, sim.altitude_for_gsd(0.06, cfg), sun_elevation_deg=25.0,
                      sun_azimuth_deg=130.0, seed=9101, image_id="LEARNED-1")
    return sim.render_scene(scene, cfg)


def test_shipped_model_finds_craters_on_a_small_simulated_frame(net, frame):
    from pipeline.evaluate.detect_eval import score

    r = frame
    t_uv, t_d = _truth(r)
    c = detect_craters_learned(r.image.astype(np.float32), net=net, gsd_km=0.06)
    s = score(np.c_[c.u_px, c.v_px], c.diameter_px, t_uv, t_d)
    # measured: 31 craters >= 10 px, recall 0.84, precision 0.91, 0.56 px
    assert s["n_true"] >= 20
    assert s["recall"] >= 0.7 and s["precision"] >= 0.8, s
    assert s["centre_err_px_median"] < 1.0
    assert np.allclose(c.diameter_km, c.diameter_px * 0.06)


def test_stage_detect_method_learned_writes_craters_csv(tmp_path, frame):
    import csv

    from pipeline.core.config import load_settings
    from pipeline.io.stagefiles import CRATER_COLUMNS
    from pipeline.run.runner import run_image
    from pipeline.simulate import simulate as sim
    from stages.correct import Correct
    from stages.detect import Detect

    r = frame
    sim.write_rendering(r, tmp_path / "in")
    settings = load_settings([], ["detect.method=learned"], default_file=None,
                             stage_configs={"correct": Correct.Config, "detect": Detect.Config})
    run_image(tmp_path / "in" / "LEARNED-1.png", settings=settings, out_dir=tmp_path / "out",
              stages=[Correct, Detect])
    path = next((tmp_path / "out").glob("*/02_detect/v*/craters.csv"))
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 5
    assert list(rows[0].keys())[: len(CRATER_COLUMNS)] == list(CRATER_COLUMNS)
    conf = np.array([float(r["confidence"]) for r in rows])
    assert np.all(np.diff(conf) <= 1e-9)
    # the raw frame's craters (the simulator's truth) at their place
    from pipeline.evaluate.detect_eval import score

    t_uv, t_d = _truth(r)
    uv = np.array([[float(x["u_px"]), float(x["v_px"])] for x in rows])
    s = score(uv, np.array([float(x["diameter_px"]) for x in rows]), t_uv, t_d)
    assert s["recall"] >= 0.6 and s["precision"] >= 0.7, s
    assert s["centre_err_px_median"] < 1.0
