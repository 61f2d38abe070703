"""The fixed camera as an Ames Stereo Pipeline pinhole model (a ``.tsai`` file).

ASP's pinhole model (its documentation, "Frame camera models"): a world point ``P`` goes to
the camera frame by ``Q = R^-1 (P - C)`` (``R`` camera-to-world, ``C`` the centre, both in
the body-fixed frame, metres), to the undistorted focal plane ``(fu Q1/Q3 + cu, fv Q2/Q3 +
cv)`` (units of ``pitch``), through the lens model to the distorted focal plane, and to
pixels by dividing by ``pitch``. ASP's pixels have the centre of the top-left pixel at
(0, 0), this project's at (0.5, 0.5) (CONVENTIONS), so ``u_asp = u - 0.5``.

Two camera models of the project are represented exactly:

* :class:`pipeline.geometry.camera.FrameCamera` (pinhole + OpenCV radial-tangential): ASP's ``TSAI``
  model, which agrees with OpenCV's since ASP 3.3.0, in pixel units (``pitch = 1``);
  ``NULL`` when it has no distortion.
* :class:`pipeline.geometry.apollo_metric.ApolloMetricCamera` (ISIS's Apollo Metric model): ASP's
  ``BrownConrady`` model, whose formula (distorted -> undistorted, in focal-plane units,
  principal point ``xp, yp``, radial ``k1..k3``, decentering ``p1, p2`` along the angle
  ``phi``) is ISIS's ``ApolloMetricDistortionMap`` term for term, in millimetres with
  ``pitch`` the rendering's mm per pixel. The project's camera frame has ``x = -x_isis``
  (``ApolloMetricCamera``), so ``xp = -xp_isis`` and ``phi = -t0``. Exact when the interior
  orientation is a scale and offset (the nominal ISIS one: ``TRANSX``/``TRANSY`` with the
  AlphaCube); a fiducial-fitted affine with rotation or skew has no ASP pinhole equivalent
  and is refused (:class:`NotRepresentable`).

The frame is the fix's (``MOON_ME``); ASP takes it with ``--datum D_MOON`` (the
reference sphere, as here).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.apollo_metric import ApolloMetricCamera
from pipeline.geometry.camera import FrameCamera

ASP_FORMAT = "VERSION_4"


class NotRepresentable(ValueError):
    """The camera model has no exact ASP pinhole equivalent."""


def _g(x: float) -> str:
    return repr(float(x))


def _vec(a) -> str:
    return " ".join(_g(v) for v in np.asarray(a, dtype=float).ravel())


def asp_pinhole_text(camera, cam_from_world, center_km) -> str:
    """The ``.tsai`` text of ``camera`` at a pose.

    Parameters
    ----------
    camera : FrameCamera or ApolloMetricCamera
    cam_from_world : array_like, shape (3, 3)
        ``R`` of ``X_cam = R X_world + t`` (CONVENTIONS).
    center_km : array_like, shape (3,)
        Camera centre, km, in the fix's frame.

    Returns
    -------
    str
        The file's text, ending with a newline.

    Raises
    ------
    NotRepresentable
        For a camera model ASP's pinhole cannot represent exactly.
    ValueError
        For a rotation that is not one, or a centre that is not finite (3,).
    """
    R = np.asarray(cam_from_world, dtype=float)
    C = np.asarray(center_km, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or \
            np.linalg.det(R) <= 0:
        raise ValueError(f"cam_from_world must be a (3, 3) rotation, got shape {R.shape}")
    if C.shape != (3,) or not np.all(np.isfinite(C)):
        raise ValueError(f"center_km must be finite, shape (3,), got {C.shape}")
    if isinstance(camera, FrameCamera):
        pitch = 1.0
        fu, fv = camera.fx, camera.fy
        cu, cv = camera.cx - 0.5, camera.cy - 0.5
        if camera.has_distortion:
            lens = ["TSAI", f"k1 = {_g(camera.k1)}", f"k2 = {_g(camera.k2)}",
                    f"p1 = {_g(camera.p1)}", f"p2 = {_g(camera.p2)}", f"k3 = {_g(camera.k3)}"]
        else:
            lens = ["NULL"]
    elif isinstance(camera, ApolloMetricCamera):
        pitch, cu, cv, lens = _apollo_metric(camera)
        fu = fv = camera.focal_length_mm
    else:
        raise NotRepresentable(f"no ASP pinhole equivalent of {type(camera).__name__}")
    lines = [ASP_FORMAT, "PINHOLE", f"fu = {_g(fu)}", f"fv = {_g(fv)}", f"cu = {_g(cu)}",
             f"cv = {_g(cv)}", "u_direction = 1 0 0", "v_direction = 0 1 0",
             "w_direction = 0 0 1", f"C = {_vec(C * 1000.0)}", f"R = {_vec(R.T)}",
             f"pitch = {_g(pitch)}", *lens]
    return "\n".join(lines) + "\n"


def _apollo_metric(camera):
    """(pitch mm/px, cu mm, cv mm, lens lines) of an ApolloMetricCamera; see the module doc."""
    A = camera.px_to_mm  # rendering px (project convention) -> distorted ISIS focal plane mm
    p = -A[0, 0]
    if not (p > 0 and np.isclose(A[1, 1], p, rtol=1e-12, atol=0.0)
            and A[0, 1] == 0.0 and A[1, 0] == 0.0):
        raise NotRepresentable(
            "the Apollo Metric interior orientation is not a scale and offset "
            f"(px_to_mm {A.tolist()}): ASP's pinhole has one pitch and no skew")
    # the project's focal plane axes (xo = -x_isis, yo = y_isis) against ASP pixels u - 0.5:
    # xo_d = p u - A02 = p (u - 0.5) - cu  =>  cu = A02 - p / 2; likewise cv = -A12 - p / 2
    cu = A[0, 2] - p / 2.0
    cv = -A[1, 2] - p / 2.0
    d = camera.distortion
    k1, k2, k3 = d.od_k
    j1, j2, t0 = d.decenter
    lens = ["BrownConrady", f"xp = {_g(-d.pp_mm[0])}", f"yp = {_g(d.pp_mm[1])}",
            f"k1 = {_g(k1)}", f"k2 = {_g(k2)}", f"k3 = {_g(k3)}", f"p1 = {_g(j1)}",
            f"p2 = {_g(j2)}", f"phi = {_g(-t0)}"]
    return p, cu, cv, lens
