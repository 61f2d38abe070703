"""An independent reference pose: a frame registered to a controlled orthomosaic.

The Apollo 15 SPICE poses (1971 tracking) are the only "truth" shipped with the real frames, and
the crater fixes disagree with them by 1.9-2.1 km and 0.6-0.7 deg. This module gives a second,
independent reference that does not use the crater catalogue: the LROC WAC global mosaic
(LOLA-controlled) draped on the LOLA DEM is rendered through the frame's own camera model at a
trial pose (:mod:`pipeline.simulate.simulate`, ``shading="mosaic"``), the real frame is
registered to that rendering by OpenCV's enhanced correlation coefficient
(``cv2.findTransformECC``, a homography, on band-passed images), and the registration is
turned into tie points (frame pixel <-> ground point: the rendering pixel's ray at the trial
pose, intersected with the DEM) from which the pose is re-fitted through the full camera
model (``scipy.optimize.least_squares``).

A homography is the right motion model here: the two views share the camera centre to within
the pose error (a few km at 100+ km range), so the parallax of the relief between them is a
fraction of a pixel; the fit's residuals say how well it holds.

Conventions: pixels per CONVENTIONS (centre of pixel [0, 0] at (0.5, 0.5)); MOON_ME, km.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from pipeline.geometry.camera import Pose, intersect_dem, project_world, rays_world
from pipeline.geometry.ortho import band_pass

__all__ = ["render_mosaic_drape", "band_pass", "register_homography", "homography_ties",
           "fit_pose_to_ties", "MosaicPose", "pose_from_mosaic"]


def render_mosaic_drape(camera, pose: Pose, sun, *, mosaic: str = "wac") -> np.ndarray:
    """An albedo mosaic draped on LOLA, seen through a camera (the simulator's ``mosaic`` shading).

    Parameters
    ----------
    camera : FrameCamera or ApolloMetricCamera
    pose : Pose
    sun : array_like, shape (3,)
        Unit vector towards the Sun (ME); the drape keeps the mosaic's own shading.
    mosaic : str, optional
        A name of :data:`pipeline.simulate.simulate.ALBEDO_FILES` (``wac``: the project's
        half-resolution WAC copy; ``wac_full``: the full mosaic beside the checkout) or a path.

    Returns
    -------
    ndarray of float32, shape (camera.height, camera.width)
    """
    from pipeline.simulate import simulate as sim

    cfg = sim.SimConfig(shading="mosaic", albedo=mosaic, albedo_scale=1.0, albedo_offset=0.0,
                        catalogue_craters=False, distractors=False,
                        roughness_rms_slope_deg=0.0, psf_sigma_px=0.0)
    return sim.render_scene(sim.Scene(0, 0, 1, seed=1), cfg, camera=camera, pose=pose,
                            sun=np.asarray(sun, float)).image.astype(np.float32)


def register_homography(image, reference, *, mask=None, max_iter: int = 500,
                        eps: float = 1e-7, init=None) -> tuple[np.ndarray, float]:
    """Homography that maps ``image`` pixels onto ``reference`` pixels (ECC maximisation).

    Parameters
    ----------
    image, reference : array_like, shape (H, W)
        The two (already band-passed) images of equal shape.
    mask : array_like of bool, shape (H, W), optional
        Pixels of ``image`` that take part (e.g. no fiducial marks, no border).
    max_iter : int, optional
    eps : float, optional
        ECC stopping criteria.
    init : array_like, shape (3, 3), optional
        Starting homography (CONVENTIONS pixels); identity by default.

    Returns
    -------
    H : ndarray, shape (3, 3)
        ``reference_uv ~ H @ [image_uv, 1]`` in CONVENTIONS pixels.
    ecc : float
        The final correlation coefficient (0..1).
    """
    a = np.asarray(image, np.float32)
    b = np.asarray(reference, np.float32)
    if a.ndim != 2 or a.shape != b.shape:
        raise ValueError(f"image and reference must be 2-D of one shape, got {a.shape}, {b.shape}")
    m = None if mask is None else np.asarray(mask, bool).astype(np.uint8)
    if m is not None and m.shape != a.shape:
        raise ValueError(f"mask shape {m.shape} differs from image shape {a.shape}")
    # OpenCV's pixel indices have the centre of pixel [0, 0] at 0: T shifts CONVENTIONS to it.
    T = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])
    W0 = np.eye(3) if init is None else T @ np.asarray(init, float) @ np.linalg.inv(T)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, int(max_iter), float(eps))
    # findTransformECC(template, input, W): input(W x) ~ template(x)
    ecc, W = cv2.findTransformECC(a, b, (W0 / W0[2, 2]).astype(np.float32),
                                  cv2.MOTION_HOMOGRAPHY, crit, m, 1)
    H = np.linalg.inv(T) @ W.astype(float) @ T
    return H / H[2, 2], float(ecc)


def homography_ties(H, *, width: int, height: int, step_px: float,
                    margin_px: float) -> tuple[np.ndarray, np.ndarray]:
    """A grid of image points and their images under a homography.

    Parameters
    ----------
    H : array_like, shape (3, 3)
    width, height : int
        Image size, px.
    step_px, margin_px : float
        Grid step and the margin left along the edges, px.

    Returns
    -------
    uv : ndarray, shape (N, 2)
        Grid points (CONVENTIONS pixels).
    uv_ref : ndarray, shape (N, 2)
        ``H`` applied to them.
    """
    H = np.asarray(H, float).reshape(3, 3)
    us = np.arange(margin_px, width - margin_px + 1e-9, step_px)
    vs = np.arange(margin_px, height - margin_px + 1e-9, step_px)
    uv = np.stack(np.meshgrid(us, vs), -1).reshape(-1, 2)
    p = np.c_[uv, np.ones(len(uv))] @ H.T
    return uv, p[:, :2] / p[:, 2:]


def fit_pose_to_ties(camera, pose0: Pose, uv, X_world) -> tuple[Pose, float]:
    """Least-squares pose from 2D-3D ties through a camera model.

    Parameters
    ----------
    camera : FrameCamera or ApolloMetricCamera
    pose0 : Pose
        Starting pose.
    uv : array_like, shape (N, 2)
        Image points, px.
    X_world : array_like, shape (N, 3)
        Their ground points, MOON_ME km.

    Returns
    -------
    pose : Pose
    rms_px : float
        RMS of the reprojection residuals (per point, 2-D), px.
    """
    uv = np.asarray(uv, float)
    X = np.asarray(X_world, float)
    if uv.ndim != 2 or uv.shape[1] != 2 or X.shape != (len(uv), 3) or len(uv) < 3:
        raise ValueError(f"need uv (N, 2) and X (N, 3), N >= 3; got {uv.shape}, {X.shape}")
    R0, C0 = pose0.R, pose0.center_km

    def pose_of(p):
        return Pose.from_center(Rotation.from_rotvec(p[:3]).as_matrix() @ R0, C0 + p[3:])

    def resid(p):
        u, _ = project_world(camera, pose_of(p), X)
        return (u - uv).ravel()

    sol = least_squares(resid, np.zeros(6), x_scale=np.r_[np.full(3, 1e-3), np.ones(3)])
    r = sol.fun.reshape(-1, 2)
    return pose_of(sol.x), float(np.sqrt((r ** 2).sum(1).mean()))


@dataclass(frozen=True)
class MosaicPose:
    """The result of :func:`pose_from_mosaic`."""

    pose: Pose
    ecc: float
    tie_rms_px: float
    n_ties: int
    shift_px_centre: tuple[float, float]   # reference minus image at the image centre, px


def pose_from_mosaic(image, camera, pose0: Pose, rendering, dem, *, band_px=(2.0, 10.0),
                     mask=None, step_px: float = 12.0, margin_px: float = 40.0) -> MosaicPose:
    """Pose of a frame from its registration to a rendering of a mosaic at a trial pose.

    Parameters
    ----------
    image : array_like, shape (H, W)
        The frame, at the rendering's pixel grid.
    camera : FrameCamera or ApolloMetricCamera
        The camera model of that pixel grid (the one the rendering was made with).
    pose0 : Pose
        The trial pose of the rendering.
    rendering : array_like, shape (H, W)
        The mosaic draped on the DEM, rendered through ``camera`` at ``pose0``.
    dem : pipeline.geometry.dem.Dem
        The DEM of the drape (rays of the rendering meet it at the tie's ground point).
    band_px : (float, float), optional
        Band-pass sigmas, px, applied to both images before the registration.
    mask : array_like of bool, shape (H, W), optional
        Valid pixels of ``image``.
    step_px, margin_px : float, optional
        Tie grid.

    Returns
    -------
    MosaicPose
    """
    img = np.asarray(image, np.float32)
    ren = np.asarray(rendering, np.float32)
    if img.shape != ren.shape or img.ndim != 2:
        raise ValueError(f"image and rendering must be 2-D of one shape: {img.shape}, {ren.shape}")
    h, w = img.shape
    lo, hi = band_px
    H, ecc = register_homography(band_pass(img, sigma_lo_px=lo, sigma_hi_px=hi),
                                 band_pass(ren, sigma_lo_px=lo, sigma_hi_px=hi), mask=mask)
    uv, uv_ref = homography_ties(H, width=w, height=h, step_px=step_px, margin_px=margin_px)
    o, d = rays_world(camera, pose0, uv_ref)
    X = intersect_dem(o, d, dem)
    ok = np.isfinite(X).all(axis=1)
    pose, rms = fit_pose_to_ties(camera, pose0, uv[ok], X[ok])
    c = H @ np.array([w / 2.0, h / 2.0, 1.0])
    shift = c[:2] / c[2] - np.array([w / 2.0, h / 2.0])
    return MosaicPose(pose=pose, ecc=ecc, tie_rms_px=rms, n_ties=int(ok.sum()),
                      shift_px_centre=(float(shift[0]), float(shift[1])))
