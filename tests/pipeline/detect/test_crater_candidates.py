"""Tests of pipeline.detect.crater_candidates (Sun-signed gradient voting) on synthetic scenes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.detect.crater_candidates import sun_gradient_votes, vote_peaks
from pipeline.detect.crater_detection import DetectOptions, detect_craters, match_craters
from pipeline.evaluate.crater_scene import crater_scene, random_craters

RADII = 8.0 * 2.0 ** (np.arange(14) / 4.0)  # 8 .. 90 px


def _gradients(img):
    sm = cv2.GaussianBlur(np.asarray(img, np.float32), (0, 0), 1.0)
    return cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3)


@pytest.fixture(scope="module")
def degraded():
    """Shallow craters (depth 0.06 D, like the simulator's degraded ones) on a rough plain."""
    rng = np.random.default_rng(4)
    cr = random_craters((512, 512), 25, min_diameter_px=24, max_diameter_px=150, rng=rng)
    img = crater_scene((512, 512), cr, sun_azimuth_deg=140.0, sun_elevation_deg=25.0,
                       roughness=0.4, noise=0.02, albedo_variation=0.05, seed=3,
                       depth_ratio=0.06)
    return img, cr


def test_votes_find_the_known_craters(degraded):
    img, cr = degraded
    gx, gy = _gradients(img)
    votes = sun_gradient_votes(gx, gy, radii_px=RADII, sun_azimuth_deg=140.0)
    assert votes.shape == (len(RADII), *img.shape)
    pk = vote_peaks(votes, radii_px=RADII, threshold=0.3)
    assert np.all(np.diff(pk[:, 3]) <= 0)  # best first
    pairs = match_craters(pk[:, :2], 2 * pk[:, 2], cr[:, :2], cr[:, 2])
    assert len(pairs) >= 0.9 * len(cr)
    # the peaks of the true craters lie near their centres, at about their radius
    err = np.hypot(*(pk[pairs[:, 0], :2] - cr[pairs[:, 1], :2]).T) / cr[pairs[:, 1], 2]
    ratio = 2 * pk[pairs[:, 0], 2] / cr[pairs[:, 1], 2]
    assert np.median(err) < 0.05
    assert np.all(np.abs(np.log(ratio)) < np.log(1.25))


def test_the_sign_of_the_sun_matters(degraded):
    """With the Sun on the other side the two crescents vote apart: weak scores."""
    img, cr = degraded
    gx, gy = _gradients(img)
    right = sun_gradient_votes(gx, gy, radii_px=RADII, sun_azimuth_deg=140.0)
    wrong = sun_gradient_votes(gx, gy, radii_px=RADII, sun_azimuth_deg=320.0)

    def at_truth(v):
        k = np.argmin(np.abs(np.log(RADII[:, None] / (cr[None, :, 2] / 2))), axis=0)
        return v[k, cr[:, 1].astype(int), cr[:, 0].astype(int)]

    assert np.median(at_truth(wrong)) < 0.5 * np.median(at_truth(right))


def test_noise_gives_weak_votes():
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.normal(size=(256, 256)).astype(np.float32), (0, 0), 1.5)
    gx, gy = _gradients(img)
    v = sun_gradient_votes(gx, gy, radii_px=RADII[:8], sun_azimuth_deg=30.0)
    assert float(v.max()) < 0.5


def test_shape_checks():
    with pytest.raises(ValueError, match="equal"):
        sun_gradient_votes(np.zeros((8, 8)), np.zeros((8, 9)), radii_px=[2.0],
                           sun_azimuth_deg=0.0)
    with pytest.raises(ValueError, match=">= 1"):
        sun_gradient_votes(np.zeros((8, 8)), np.zeros((8, 8)), radii_px=[0.5],
                           sun_azimuth_deg=0.0)
    with pytest.raises(ValueError, match="R ="):
        vote_peaks(np.zeros((2, 8, 8)), radii_px=[2.0], threshold=0.5)


def test_detector_uses_the_votes(degraded):
    """In detect_craters the votes add candidates that become detections of true craters."""
    img, cr = degraded

    def found(**kw):
        det = detect_craters(img, sun_azimuth_deg=140.0, sun_elevation_deg=25.0,
                             options=DetectOptions(**kw))
        pairs = match_craters(np.c_[det.u_px, det.v_px], det.diameter_px, cr[:, :2], cr[:, 2])
        return det, pairs

    det, pairs = found()
    assert det.stats["n_vote_peaks"] > 0 and det.stats["n_from_votes"] > 0
    assert det.extra["from_votes"][pairs[:, 0]].sum() >= 1
    assert np.all((det.confidence > 0.0) & (det.confidence <= 1.0))
    # (no loss from the extra candidates: at least as many true craters as without them)
    _, without = found(vote_threshold=np.inf)
    assert len(pairs) >= len(without)
    # nearly every crater has a candidate and a rim fit (the confidence decides)
    _, every = found(min_confidence=0.0)
    assert len(every) >= 0.95 * len(cr)
