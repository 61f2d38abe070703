"""The ASP pinhole export against ASP's documented pinhole equations.

The projector below is written from ASP's documentation ("Frame camera models": ``Q = R^-1
(P - C)``, ``(fu Q1/Q3 + cu, fv Q2/Q3 + cv)``, the lens model, divide by ``pitch``) and
Vision Workbench's ``BrownConradyDistortion::undistorted_coordinates``, not from the
project's camera code, so it checks the file, not the writer against itself.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.geometry.apollo_metric import ApolloMetricCamera
from pipeline.geometry.camera import FrameCamera, camera_from_sidecar, intersect_sphere
from pipeline.io.asp_camera import NotRepresentable, asp_pinhole_text

REPO = Path(__file__).resolve().parents[3]


def _parse(text: str) -> tuple[dict, str]:
    keys, model = {}, None
    lines = text.strip().splitlines()
    assert lines[:2] == ["VERSION_4", "PINHOLE"]
    for line in lines[2:]:
        if "=" in line:
            k, v = line.split("=", 1)
            keys[k.strip()] = np.array([float(x) for x in v.split()])
        else:
            assert model is None, "one lens model line"
            model = line.strip()
    return keys, model


def _asp_project(text: str, P_m: np.ndarray) -> np.ndarray:
    """World points (N, 3) m -> ASP pixels (N, 2), top-left pixel's centre at (0, 0)."""
    k, model = _parse(text)
    R = k["R"].reshape(3, 3)
    Q = (P_m - k["C"]) @ R  # R^-1 (P - C) for each row
    fu, fv, cu, cv = (float(k[n][0]) for n in ("fu", "fv", "cu", "cv"))
    und = np.c_[fu * Q[:, 0] / Q[:, 2] + cu, fv * Q[:, 1] / Q[:, 2] + cv]
    if model == "NULL":
        dist = und
    elif model == "TSAI":  # OpenCV radial-tangential in normalised coordinates
        x, y = (und[:, 0] - cu) / fu, (und[:, 1] - cv) / fv
        k1, k2, k3, p1, p2 = (float(k[n][0]) for n in ("k1", "k2", "k3", "p1", "p2"))
        r2 = x * x + y * y
        rad = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        dist = np.c_[xd * fu + cu, yd * fv + cv]
    elif model == "BrownConrady":  # distorted -> undistorted; invert it by Newton
        pp = np.array([k["xp"][0], k["yp"][0]])
        kk = [float(k[n][0]) for n in ("k1", "k2", "k3")]
        p1, p2, phi = (float(k[n][0]) for n in ("p1", "p2", "phi"))
        off = np.array([cu, cv])

        def undistorted(p):
            inter = p - pp - off
            r2 = np.sum(inter ** 2, axis=1)
            radial = 1 + kk[0] * r2 + kk[1] * r2 ** 2 + kk[2] * r2 ** 3
            tang = p1 * r2 + p2 * r2 ** 2
            out = inter * radial[:, None]
            out[:, 0] -= tang * np.sin(phi)
            out[:, 1] += tang * np.cos(phi)
            return out + off

        dist = und.copy()
        h = 1e-6
        for _ in range(20):
            e = undistorted(dist) - und
            J = np.stack([(undistorted(dist + [h, 0]) - undistorted(dist - [h, 0])) / (2 * h),
                          (undistorted(dist + [0, h]) - undistorted(dist - [0, h])) / (2 * h)],
                         axis=2)
            dist = dist - np.linalg.solve(J, e[:, :, None])[:, :, 0]
        assert np.max(np.abs(undistorted(dist) - und)) < 1e-12
    else:
        raise AssertionError(f"lens model {model}")
    return dist / float(k["pitch"][0])


def _ground_points(camera, R, C_km, n: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """A grid of pixels over the image and their points on the sphere, km."""
    u, v = np.meshgrid(np.linspace(1, camera.width - 1, n), np.linspace(1, camera.height - 1, n))
    uv = np.c_[u.ravel(), v.ravel()]
    d = camera.unproject(uv) @ R  # camera -> world directions
    X = intersect_sphere(np.broadcast_to(C_km, d.shape), d)
    ok = np.all(np.isfinite(X), axis=1)
    return uv[ok], X[ok]


def _sample(image_id: str = "AS15-M-0297"):
    side = json.loads((REPO / "sample_images" / f"{image_id}.json").read_text())
    cam = camera_from_sidecar(side["camera"])
    R = np.array(side["prior"]["cam_from_world_rotation"], float)
    C = np.array(side["prior"]["position_km"], float)
    return cam, R, C


def test_apollo_metric_frame_is_asp_brown_conrady_exactly():
    cam, R, C = _sample()
    assert isinstance(cam, ApolloMetricCamera)
    text = asp_pinhole_text(cam, R, C)
    uv, X = _ground_points(cam, R, C)
    assert len(uv) == 81
    asp = _asp_project(text, X * 1000.0)
    assert np.max(np.abs(asp + 0.5 - uv)) < 1e-6
    k, model = _parse(text)
    assert model == "BrownConrady"
    assert np.allclose(k["C"], C * 1000.0, rtol=0, atol=1e-6)  # metres
    assert np.allclose(k["R"].reshape(3, 3), R.T)  # camera-to-world
    assert k["pitch"][0] == pytest.approx(0.005 * 22900 / 1012)  # mm per rendering pixel
    # the signs matter at this accuracy: ISIS's own xp (the project's camera has x = -x_isis)
    # moves every pixel by 2 xp / pitch = 0.11 px, and the distortion is 0.3-0.4 px at the corners
    xp = f"xp = {-cam.distortion.pp_mm[0]!r}"
    wrong_xp = text.replace(xp, f"xp = {cam.distortion.pp_mm[0]!r}")
    assert wrong_xp != text
    assert np.max(np.abs(_asp_project(wrong_xp, X * 1000.0) + 0.5 - uv)) > 0.1
    t0 = cam.distortion.decenter[2]
    wrong_phi = text.replace(f"phi = {-t0!r}", f"phi = {t0!r}")
    assert wrong_phi != text  # decentering: 0.02 px at the corners, a million times the match
    assert np.max(np.abs(_asp_project(wrong_phi, X * 1000.0) + 0.5 - uv)) > 1e-3
    no_lens = text.split("BrownConrady")[0] + "NULL\n"
    assert np.max(np.abs(_asp_project(no_lens, X * 1000.0) + 0.5 - uv)) > 0.2


def test_opencv_frame_camera_is_asp_tsai_exactly():
    cam = FrameCamera(1000, 800, 900.0, 910.0, 500.3, 400.2, k1=-0.21, k2=0.06, k3=-0.01,
                      p1=0.0012, p2=-0.0021)
    R = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # nadir over +z
    C = np.array([0.0, 0.0, 1737.4 + 100.0])
    uv, X = _ground_points(cam, R, C)
    text = asp_pinhole_text(cam, R, C)
    assert _parse(text)[1] == "TSAI"
    assert np.max(np.abs(_asp_project(text, X * 1000.0) + 0.5 - uv)) < 1e-6
    plain = FrameCamera(1000, 800, 900.0, 910.0, 500.3, 400.2)
    uv, X = _ground_points(plain, R, C)
    text = asp_pinhole_text(plain, R, C)
    assert _parse(text)[1] == "NULL"
    assert np.max(np.abs(_asp_project(text, X * 1000.0) + 0.5 - uv)) < 1e-6


def test_skewed_interior_orientation_is_refused():
    cam, R, C = _sample()
    A = cam.px_to_mm.copy()
    A[0, 1] = 1e-4  # a fiducial fit with a little skew
    skewed = ApolloMetricCamera(cam.width, cam.height, A, focal_length_mm=cam.focal_length_mm,
                                distortion=cam.distortion)
    with pytest.raises(NotRepresentable, match="scale and offset"):
        asp_pinhole_text(skewed, R, C)
    with pytest.raises(ValueError, match="rotation"):
        asp_pinhole_text(cam, -R, C)
