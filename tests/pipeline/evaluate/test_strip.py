"""pipeline.evaluate.strip: the joint fix of a strip of frames, on synthetic strips, poses known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.evaluate.strip import StripFrame, enu_axes, fit_strip
from pipeline.geometry.camera import FrameCamera, Pose, project_world
from pipeline.geometry.selenography import latlon_to_xyz

S_XY, S_H, S_PX = 0.3, 0.2, 0.3  # catalogue error (km) and detection noise (px)


def _strip(seed, n_frames=3, n_craters=60):
    """Nadir frames 100 km up, 30 km apart along the equator; craters whose catalogue
    positions are off by the catalogue error (the same offset in every frame)."""
    rng = np.random.default_rng(seed)
    cam = FrameCamera(1000, 1000, 700.0, 700.0, 500.0, 500.0)
    lat = rng.uniform(-2, 2, n_craters)
    lon = rng.uniform(-3, 2 + n_frames, n_craters)
    X = latlon_to_xyz(lat, lon, np.zeros(n_craters))
    true_off = np.einsum("mk,mkj->mj", rng.normal(size=(n_craters, 3)) * [S_XY, S_XY, S_H],
                         enu_axes(X))
    frames, centres = [], []
    for i in range(n_frames):
        G = latlon_to_xyz(np.array([0.0]), np.array([1.0 * i]), np.array([0.0]))[0]
        up = G / np.linalg.norm(G)
        east = np.cross([0.0, 0.0, 1.0], up)
        east /= np.linalg.norm(east)
        R = np.array([east, -np.cross(up, east), -up])
        C = G + 100.0 * up
        uv, front = project_world(cam, Pose.from_center(R, C), X + true_off)
        k = np.flatnonzero(front & np.all((uv > 0) & (uv < 1000), axis=1))
        R0 = Rotation.from_rotvec(rng.normal(0, 0.002, 3)).as_matrix() @ R
        frames.append(StripFrame(cam, R0, C + rng.normal(0, 2.0, 3),
                                 uv[k] + rng.normal(0, S_PX, (len(k), 2)), k,
                                 np.full(len(k), S_PX)))
        centres.append(C)
    return frames, X, np.array(centres)


def test_shared_craters_and_baselines_beat_single_frames():
    """Over 4 strips: one frame alone is 0.2-0.9 km off (its craters' catalogue errors);
    the joint fit with exact baselines is 3x closer, and its covariance is honest."""
    single, joint, nees = [], [], []
    for seed in range(4):
        frames, X, C = _strip(seed)
        fit = fit_strip(frames, X, S_XY, S_H, baselines=np.diff(C, axis=0),
                        baseline_sigma_km=0.01)
        assert fit.success and fit.n_shared > 20
        assert np.all(fit.rms_px < 3 * S_PX)
        for i, f in enumerate(frames):
            one = fit_strip([f], X, S_XY, S_H)
            single.append(np.linalg.norm(one.C[0] - C[i]))
            e = fit.C[i] - C[i]
            joint.append(np.linalg.norm(e))
            nees.append(e @ np.linalg.solve(fit.position_cov(i), e))
    assert np.mean(joint) < np.mean(single) / 2.5
    assert 1.0 < np.mean(nees) < 6.0  # 3 expected; 12 correlated samples (4 strips)


def test_without_baselines_the_shared_craters_still_help():
    frames, X, C = _strip(3)
    joint = fit_strip(frames, X, S_XY, S_H)
    single = [np.linalg.norm(fit_strip([f], X, S_XY, S_H).C[0] - C[i])
              for i, f in enumerate(frames)]
    assert np.mean(np.linalg.norm(joint.C - C, axis=1)) < np.mean(single)


def test_shapes_are_checked():
    frames, X, C = _strip(0, n_frames=2)
    with pytest.raises(ValueError, match="baselines"):
        fit_strip(frames, X, S_XY, S_H, baselines=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="shape"):
        fit_strip(frames, X[:, :2], S_XY, S_H)
    bad = StripFrame(frames[0].camera, frames[0].R0, frames[0].C0, frames[0].uv,
                     frames[0].crater[:-1], frames[0].sigma_px)
    with pytest.raises(ValueError, match="must agree"):
        fit_strip([bad], X, S_XY, S_H)
    with pytest.raises(ValueError, match="positive"):
        fit_strip(frames, X, 0.0, S_H)
