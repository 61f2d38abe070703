"""pipeline.correct.correction (and its kornia backend): synthetic cases and real frames."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.correct import correction as corr
from pipeline.geometry.camera import FrameCamera

REPO = Path(__file__).resolve().parents[3]
LAYOUT = REPO / "data" / "correct" / "apollo15_metric_fiducials.json"
SAMPLE = REPO / "sample_images" / "AS15-M-0297.png"


def _triangles(shape, polys, *, value=0.0, background=180.0, seed=0, ss=20):
    """Dark polygons rendered by supersampling (independent of pipeline.correct.correction)."""
    rng = np.random.default_rng(seed)
    img = np.full(shape, background, np.float32) + rng.normal(0, 3, shape).astype(np.float32)
    hi = np.zeros((shape[0] * ss, shape[1] * ss), np.uint8)
    for p in polys:
        cv2.fillPoly(hi, [np.round(p * ss - 0.5).astype(np.int32)], 1)
    a = hi.reshape(shape[0], ss, shape[1], ss).mean(axis=(1, 3))
    return (img * (1 - a) + value * a).astype(np.float32)


def _layout_polys(width=1012):
    doc = json.loads(LAYOUT.read_text())
    pitch = doc["scan_pitch_mm"] * doc["scan_size_px"] / width
    return [np.asarray(m["polygon_mm"]) / pitch + width / 2.0 for m in doc["marks"]]


def test_fiducials_recover_a_known_affine():
    polys = _layout_polys()
    a = np.array([[1.002, 0.001, -1.3], [-0.0015, 0.999, 0.8]])
    moved = [p @ a[:, :2].T + a[:, 2] for p in polys]
    img = _triangles((1012, 1012), moved)
    meas, marks = corr.find_fiducials(img, polys, search_px=6)
    nominal = np.array([corr.polygon_centroid(p) for p in polys])
    truth = np.array([corr.polygon_centroid(p) for p in moved])
    assert np.all(np.isfinite(meas))
    # measured accuracy of the template match: 0.1-0.35 px per mark (docs/correct.md)
    assert np.max(np.abs(meas - truth)) < 0.4
    fit = corr.fit_fiducial_affine(meas, nominal)
    assert fit and fit.n_used == 4
    assert fit.rms_px < 0.3
    # an identity fit misses the shift (-1.3, 0.8) by 1.3 and 0.8 px and the linear part by
    # 2e-3: the tolerances lie between that and the 0.22 px, 3e-4 measured
    assert np.allclose(fit.raw_from_nominal[:, 2], a[:, 2], rtol=0, atol=0.4)
    assert np.allclose(fit.raw_from_nominal[:, :2], a[:, :2], rtol=0, atol=1e-3)
    centre = np.array([506.0, 506.0])
    assert np.allclose(fit.raw_from_nominal[:, :2] @ centre + fit.raw_from_nominal[:, 2],
                       a[:, :2] @ centre + a[:, 2], rtol=0, atol=0.1)
    assert marks.sum() > 200


def test_fiducial_fit_needs_three_marks():
    nominal = np.array([[10.0, 10], [100, 10], [10, 100], [100, 100]])
    meas = nominal.copy()
    meas[1:] = np.nan
    fit = corr.fit_fiducial_affine(meas, nominal)
    assert not fit
    assert "1 fiducial" in fit.message
    with pytest.raises(ValueError, match="shape"):
        corr.fit_fiducial_affine(np.zeros((4, 3)), nominal)


def test_fiducials_on_the_real_apollo_frame():
    img = cv2.imread(str(SAMPLE), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    polys = _layout_polys(img.shape[1])
    meas, _ = corr.find_fiducials(img, polys)
    nominal = np.array([corr.polygon_centroid(p) for p in polys])
    fit = corr.fit_fiducial_affine(meas, nominal)
    assert fit.n_used == 4
    # the SML scans are registered on their marks: a near-identity affine, sub-pixel residuals
    assert fit.rms_px < 0.5
    assert np.allclose(fit.raw_from_nominal[:, :2], np.eye(2), atol=0.005)


def test_maps_undo_a_known_distortion():
    cam = FrameCamera(200, 160, 180.0, 180.0, 100.2, 79.7, k1=-0.08, k2=0.01, p1=0.001)
    mu, mv = corr.correction_maps((160, 200), fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
                                  project=cam.project)
    # a corrected pixel's ray, projected by the camera, lands where the map says
    uv = np.array([[10.5, 20.5], [150.5, 120.5]])
    rays = np.c_[(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy, np.ones(2)]
    raw = cam.project(rays)
    assert np.allclose(corr.corrected_to_raw(uv, mu, mv), raw, atol=1e-3)
    back = corr.raw_to_corrected(raw, mu, mv)
    assert np.allclose(back, uv, atol=1e-3)
    grid = corr.mapping_grid(mu, mv, step_px=8)
    pts = np.random.default_rng(1).uniform([1, 1], [199, 159], (50, 2))
    # an 8 px grid of this strong distortion (k1 = -0.08) interpolates to 0.02 px
    assert np.allclose(corr.grid_corrected_to_raw(pts, grid), corr.corrected_to_raw(pts, mu, mv),
                       atol=0.02)
    # resampling a raw image of a point grid puts the dots back on straight lines
    raw_img = np.zeros((160, 200), np.float32)
    raw_img[::10, :] = 1.0
    out = corr.remap_image(raw_img, mu, mv)
    assert out.shape == (160, 200)
    assert np.isnan(out).sum() < 0.2 * out.size


def test_validity_mask_borders_marks_saturation():
    raw = np.full((100, 120), 100.0, np.float32)
    raw[40:50, 40:50] = 255.0
    marks = np.zeros_like(raw, bool)
    marks[0:10, 55:65] = True
    mu, mv = corr.correction_maps((100, 120), fx=100, fy=100, cx=60, cy=50)
    m = corr.validity_mask(raw, mu, mv, raw_invalid=marks, border_px=4, saturation=255,
                           dilate_px=1)
    assert not m[45, 45] and not m[5, 60] and not m[1, 1] and not m[50, 118]
    assert m[70, 70] and m[50, 30]


def test_view_angles_nadir_and_photometric_flattening():
    from pipeline.correct import photometry

    r = 1737.4
    C = np.array([r + 100.0, 0, 0])
    # camera looking down -x: rows of R are the camera axes in the world frame
    R = np.array([[0, 1.0, 0], [0, 0, -1.0], [-1.0, 0, 0]])
    sun = np.array([np.cos(np.radians(30)), np.sin(np.radians(30)), 0])
    inc, emi, pha = corr.view_angles((64, 64), fx=200, fy=200, cx=32, cy=32, rotation=R,
                                     center_km=C, sun_direction=sun)
    assert abs(inc[32, 32] - 30.0) < 0.5 and emi[32, 32] < 0.5
    assert abs(pha[32, 32] - 30.0) < 0.5
    # an image rendered with Lommel-Seeliger is flat after normalisation
    ci, ce = np.cos(np.radians(inc)), np.cos(np.radians(emi))
    img = (0.3 * photometry.lommel_seeliger(ci, ce)).astype(np.float32)
    flat = corr.photometric_normalise(img, inc, emi, pha, model="lommel_seeliger")
    assert np.nanstd(flat) / np.nanmean(flat) < 1e-4
    assert np.nanstd(img) / np.nanmean(img) > 1e-3


def test_contrast_normalise_methods():
    rng = np.random.default_rng(3)
    x = (rng.normal(0, 1, (128, 128)) * 5 + np.linspace(0, 50, 128)[None]).astype(np.float32)
    mask = np.ones_like(x, bool)
    mask[:, :8] = False
    for method in ("local", "clahe", "global"):
        y = corr.contrast_normalise(x, mask, method=method, sigma_px=16)
        assert y.shape == x.shape and np.all(y[:, :8] == 0)
        assert abs(float(y[mask].mean())) < 0.2 and 0.6 < float(y[mask].std()) < 1.4
    with pytest.raises(ValueError, match="unknown contrast"):
        corr.contrast_normalise(x, method="bogus")


def test_kornia_backend_agrees_with_opencv():
    from pipeline.correct import correction_kornia as ck

    if not ck.available():
        pytest.skip("torch/kornia not installed (pip install selenofix[gpu]); the OpenCV "
                    "backend is the default")
    cam = FrameCamera(160, 128, 150.0, 150.0, 80.3, 63.9, k1=-0.05, k2=0.004)
    rng = np.random.default_rng(0)
    raw = cv2.GaussianBlur(rng.uniform(0, 255, (128, 160)).astype(np.float32), (0, 0), 2)
    raw[5:9, 5:9] = np.nan
    mu, mv = corr.correction_maps(raw.shape, fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
                                  project=cam.project)
    a = corr.remap_image(raw, mu, mv)
    valid = np.isfinite(a)
    ca = corr.contrast_normalise(a, valid, method="local", sigma_px=8)
    kb, kn = ck.correct_batch(np.stack([raw, raw]), mu, mv, valid=valid, contrast="local",
                              sigma_px=8, device="cpu")
    both = np.isfinite(a) & np.isfinite(kb[0])
    assert (np.isfinite(a) == np.isfinite(kb[0])).mean() > 0.995
    rng_ = float(np.nanmax(raw) - np.nanmin(raw))
    # OpenCV's remap quantises bilinear weights to 1/32 px: agreement to 1e-3 of the range
    assert np.max(np.abs(a - kb[0])[both]) < 1e-3 * rng_
    assert np.max(np.abs(ca - kn[0])[both]) < 1e-2
    assert np.allclose(kn[0], kn[1])
