"""The mosaic registration reference pose (pipeline/evaluate/mosaic_registration.py)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.config import DEFAULT_DEM
from pipeline.evaluate import mosaic_registration as mr
from pipeline.geometry.apollo_metric import AlphaCube
from pipeline.geometry.camera import Pose, camera_from_sidecar
from pipeline.geometry.dem import open_dem


def _angle_deg(Ra, Rb):
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(Ra @ Rb.T).as_rotvec())))


@pytest.fixture(scope="module")
def apollo(repo_root):
    side = json.loads((repo_root / "sample_images/AS15-M-0297.json").read_text())
    truth = json.loads((repo_root / "sample_images/AS15-M-0297.truth.json").read_text())
    n = 240
    cam = camera_from_sidecar(side["camera"]).for_rendering(AlphaCube.full_frame(n, n))
    pose = Pose.from_center(np.array(truth["cam_from_world_rotation"]),
                            np.array(truth["position_km"]))
    return cam, pose, np.array(side["sun"]["direction"]), open_dem(DEFAULT_DEM), n


def test_register_homography_recovers_a_known_shift():
    rng = np.random.default_rng(3)
    ref = cv2.GaussianBlur(rng.normal(size=(160, 160)).astype(np.float32), (0, 0), 3)
    # image(u, v) = ref(u + 2.3, v - 1.4): the homography maps image pixels onto ref pixels
    M = np.float32([[1, 0, 2.3], [0, 1, -1.4]])
    img = cv2.warpAffine(ref, M, (160, 160), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP)
    mask = np.zeros(img.shape, bool)
    mask[12:-12, 12:-12] = True
    H, ecc = mr.register_homography(img, ref, mask=mask)
    assert ecc > 0.99
    p = H @ np.array([80.0, 80.0, 1.0])
    assert np.allclose(p[:2] / p[2] - 80.0, [2.3, -1.4], atol=0.08)


def test_pose_from_mosaic_recovers_a_known_pose(apollo):
    """Synthetic: the 'frame' is the drape at a pose 2 km and 0.4 deg from the trial pose."""
    cam, pose, sun, dem, n = apollo
    rng = np.random.default_rng(1)
    d = rng.normal(size=3)
    C_true = pose.center_km + 2.0 * d / np.linalg.norm(d)
    R_true = Rotation.from_rotvec(np.radians(0.4) * np.array([0.6, -0.8, 0.0])).as_matrix() @ pose.R
    frame = mr.render_mosaic_drape(cam, Pose.from_center(R_true, C_true), sun)
    trial = mr.render_mosaic_drape(cam, pose, sun)
    mask = np.zeros(frame.shape, bool)
    mask[12:-12, 12:-12] = True
    res = mr.pose_from_mosaic(frame, cam, pose, trial, dem, band_px=(1.0, 8.0), mask=mask,
                              step_px=8.0, margin_px=20.0)
    assert res.ecc > 0.9
    assert _angle_deg(res.pose.R, R_true) < 0.05
    # the error before (2 km) is cut by at least 4x in one pass
    assert np.linalg.norm(res.pose.center_km - C_true) < 0.5
    assert res.tie_rms_px < 0.5


def test_the_real_frame_sits_off_its_spice_pose(apollo, repo_root):
    """Real data: AS15-M-0297 registered to the WAC mosaic copy (4.2 km px) lands 0.3-0.8 deg
    from the 1971 SPICE pointing (0.60 deg with the full mosaic, bench_real_reference.py)."""
    from pipeline.io.imageio import read_image

    cam, pose, sun, dem, n = apollo
    frame, _ = read_image(repo_root / "sample_images/AS15-M-0297.png")
    frame = cv2.resize(np.asarray(frame, np.float32), (n, n), interpolation=cv2.INTER_AREA)
    mask = np.zeros(frame.shape, bool)
    mask[12:-12, 12:-12] = True
    trial = mr.render_mosaic_drape(cam, pose, sun)
    res = mr.pose_from_mosaic(frame, cam, pose, trial, dem, band_px=(1.5, 10.0), mask=mask,
                              step_px=8.0, margin_px=20.0)
    assert res.ecc > 0.5
    off = _angle_deg(res.pose.R, pose.R)
    assert 0.2 < off < 0.9, off
    # the shift at the frame centre: the drape lies up-left of the frame, as the craters do
    du, dv = res.shift_px_centre
    assert du < 0 < dv, res.shift_px_centre


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="one shape"):
        mr.register_homography(np.zeros((10, 10)), np.zeros((10, 12)))
    with pytest.raises(ValueError, match="sigma_lo_px"):
        mr.band_pass(np.zeros((10, 10)), sigma_lo_px=3, sigma_hi_px=2)
