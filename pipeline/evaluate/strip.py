"""Joint fix of a strip of frames: the craters they share and the orbit's baselines.

A single-frame fix (stage ``resect``) treats the catalogue error of each crater as noise of
that frame. Frames of one strip see the same craters, so the same catalogue errors, and those
errors then move the frames' fixes together or apart in ways their covariances do not show.
:func:`fit_strip` estimates all poses at once with one position offset per crater (a
parameter with the catalogue error as its prior, shared by every frame that sees the crater)
and, optionally, the baselines between consecutive frames (``C[i+1] - C[i]``) as
measurements: over seconds an orbit's shape is known far better than where it is (for the
Apollo 15 frames, SPICE baselines agree with an independent registration to 0.2-0.3 km while
its positions are 1.3 km off; docs/real-frames.md).

The fit is a weighted least squares (:func:`scipy.optimize.least_squares`, trust region) over
the whitened residuals: reprojection through each frame's camera model, the crater offsets
against their prior (east/north/up sigmas) and the baselines against theirs. The covariance
is the inverse of the normal matrix, scaled by the a-posteriori variance factor when that is
above 1, as in stage ``resect``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from pipeline.geometry.camera import Pose, project_world
from pipeline.science.regression_diagnostics import tangent_basis

__all__ = ["StripFrame", "StripFit", "fit_strip", "enu_axes"]


@dataclass
class StripFrame:
    """One frame of a strip: its camera, a starting pose and its crater observations.

    Attributes
    ----------
    camera : camera model
        :mod:`pipeline.geometry.camera` protocol (``project``); pixels are the camera's own (raw).
    R0 : ndarray, shape (3, 3)
        Starting ``cam_from_world`` rotation.
    C0 : ndarray, shape (3,)
        Starting camera centre, ME km.
    uv : ndarray, shape (N, 2)
        Detected crater centres, px.
    crater : ndarray, shape (N,), int
        Row of each observation in the strip's crater table (``X`` of :func:`fit_strip`).
    sigma_px : ndarray, shape (N,)
        Detection noise of each coordinate, px.
    offset_px : ndarray, shape (N, 2), optional
        Added to each projection (e.g. the rim-ellipse centre offset of stage ``resect``).
    """

    camera: object
    R0: np.ndarray
    C0: np.ndarray
    uv: np.ndarray
    crater: np.ndarray
    sigma_px: np.ndarray
    offset_px: np.ndarray | None = None


@dataclass
class StripFit:
    """Result of :func:`fit_strip`.

    Attributes
    ----------
    R : ndarray, shape (F, 3, 3)
        ``cam_from_world`` rotations.
    C : ndarray, shape (F, 3)
        Camera centres, ME km.
    cov : ndarray, shape (6F, 6F)
        Covariance of ``(phi_0, C_0, phi_1, C_1, ...)``; ``phi`` a small rotation (rad)
        applied on the left of ``R``, ``C`` in km.
    offsets_km : ndarray, shape (M, 3)
        Estimated crater offsets, ME km.
    chi2 : float
        Sum of the squared whitened residuals.
    dof : int
    rms_px : ndarray, shape (F,)
        Reprojection RMS per frame, px.
    n_shared : int
        Craters seen by more than one frame.
    success : bool
    """

    R: np.ndarray
    C: np.ndarray
    cov: np.ndarray
    offsets_km: np.ndarray
    chi2: float
    dof: int
    rms_px: np.ndarray
    n_shared: int
    success: bool

    def position_cov(self, i: int) -> np.ndarray:
        """Position covariance of frame ``i``, km^2, shape (3, 3)."""
        return self.cov[6 * i + 3:6 * i + 6, 6 * i + 3:6 * i + 6]


def enu_axes(X) -> np.ndarray:
    """Local east, north, up unit vectors (rows) at points on the sphere.

    Parameters
    ----------
    X : array_like, shape (M, 3)
        Points, ME km (east and north:
        :func:`pipeline.science.regression_diagnostics.tangent_basis`).

    Returns
    -------
    ndarray, shape (M, 3, 3)
    """
    X = np.asarray(X, float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"X must have shape (M, 3), got {X.shape}")
    up = X / np.linalg.norm(X, axis=1, keepdims=True)
    return np.concatenate([tangent_basis(X), up[:, None, :]], axis=1)


def _check(frames, X, sigma_xy_km, sigma_h_km, baselines):
    X = np.asarray(X, float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"X must have shape (M, 3), got {X.shape}")
    M = len(X)
    s_xy = np.broadcast_to(np.asarray(sigma_xy_km, float), (M,))
    s_h = np.broadcast_to(np.asarray(sigma_h_km, float), (M,))
    if np.any(s_xy <= 0) or np.any(s_h <= 0):
        raise ValueError("catalogue sigmas must be positive")
    if not frames:
        raise ValueError("a strip needs at least one frame")
    for k, f in enumerate(frames):
        n = len(np.asarray(f.uv))
        if np.shape(f.uv) != (n, 2) or np.shape(f.crater) != (n,) or np.shape(f.sigma_px) != (n,):
            raise ValueError(f"frame {k}: uv (N, 2), crater (N,) and sigma_px (N,) must agree")
        if f.offset_px is not None and np.shape(f.offset_px) != (n, 2):
            raise ValueError(f"frame {k}: offset_px must have shape ({n}, 2)")
        if n and (np.min(f.crater) < 0 or np.max(f.crater) >= M):
            raise ValueError(f"frame {k}: crater rows outside the table of {M}")
    if baselines is not None and np.shape(baselines) != (len(frames) - 1, 3):
        raise ValueError(f"baselines must have shape ({len(frames) - 1}, 3), "
                         f"got {np.shape(baselines)}")
    return X, s_xy, s_h


def _sparsity(frames, M: int, with_baselines: bool):
    """Which parameters each residual depends on (finite differences in groups)."""
    from scipy.sparse import lil_matrix

    F = len(frames)
    n_res = sum(2 * len(f.uv) for f in frames) + 3 * M + (3 * (F - 1) if with_baselines else 0)
    S = lil_matrix((n_res, 6 * F + 3 * M), dtype=int)
    r = 0
    for i, f in enumerate(frames):
        for c in f.crater:
            S[r:r + 2, 6 * i:6 * i + 6] = 1
            S[r:r + 2, 6 * F + 3 * c:6 * F + 3 * c + 3] = 1
            r += 2
    for c in range(M):
        S[r:r + 3, 6 * F + 3 * c:6 * F + 3 * c + 3] = 1
        r += 3
    if with_baselines:
        for i in range(F - 1):
            S[r:r + 3, 6 * i + 3:6 * i + 6] = 1
            S[r:r + 3, 6 * (i + 1) + 3:6 * (i + 1) + 6] = 1
            r += 3
    return S


def fit_strip(frames, X, sigma_xy_km, sigma_h_km, *, baselines=None,
              baseline_sigma_km: float = 0.05, max_nfev: int = 100) -> StripFit:
    """Joint poses of a strip of frames with shared crater offsets and baseline constraints.

    Parameters
    ----------
    frames : sequence of StripFrame
        In orbit order (the baselines join consecutive frames).
    X : array_like, shape (M, 3)
        The craters' catalogue points, ME km (as the single-frame fit uses them, e.g. on the
        rim plane).
    sigma_xy_km, sigma_h_km : float or array_like, shape (M,)
        Catalogue error of each crater: horizontal (each of east, north) and vertical, km.
    baselines : array_like, shape (F - 1, 3), optional
        ``C[i + 1] - C[i]``, ME km, from the trajectory; None: no constraint.
    baseline_sigma_km : float, optional
        Error of each baseline component, km.
    max_nfev : int, optional
        Function evaluations of the optimiser (each a numerical Jacobian).

    Returns
    -------
    StripFit
    """
    X, s_xy, s_h = _check(frames, X, sigma_xy_km, sigma_h_km, baselines)
    F, M = len(frames), len(X)
    E = enu_axes(X)
    scale = np.c_[s_xy, s_xy, s_h]                    # (M, 3)
    seen = np.zeros(M, int)
    for f in frames:
        seen[np.unique(np.asarray(f.crater, int))] += 1
    frames = [StripFrame(f.camera, np.asarray(f.R0, float), np.asarray(f.C0, float),
                         np.asarray(f.uv, float), np.asarray(f.crater, int),
                         np.asarray(f.sigma_px, float),
                         None if f.offset_px is None else np.asarray(f.offset_px, float))
              for f in frames]

    def unpack(p):
        poses = p[:6 * F].reshape(F, 6)
        w = p[6 * F:].reshape(M, 3)                   # whitened offsets
        offsets = np.einsum("mk,mkj->mj", w * scale, E)
        return poses, w, offsets

    def pose_of(poses, i):
        f = frames[i]
        return Rotation.from_rotvec(poses[i, :3]).as_matrix() @ f.R0, f.C0 + poses[i, 3:]

    def projected(f, R, C, offsets):
        uv, _ = project_world(f.camera, Pose.from_center(R, C), X[f.crater] + offsets[f.crater])
        return uv if f.offset_px is None else uv + f.offset_px

    def residuals(p):
        poses, w, offsets = unpack(p)
        out = []
        for i, f in enumerate(frames):
            uv = projected(f, *pose_of(poses, i), offsets)
            out.append(((uv - f.uv) / f.sigma_px[:, None]).ravel())
        out.append(w.ravel())
        if baselines is not None:
            Cs = np.array([f.C0 for f in frames]) + poses[:, 3:]
            out.append(((Cs[1:] - Cs[:-1] - np.asarray(baselines, float))
                        / baseline_sigma_km).ravel())
        return np.concatenate(out)

    p0 = np.zeros(6 * F + 3 * M)
    res = least_squares(residuals, p0, method="trf", x_scale="jac", max_nfev=max_nfev,
                        jac_sparsity=_sparsity(frames, M, baselines is not None))
    poses, _, offsets = unpack(res.x)
    n_obs = sum(2 * len(f.uv) for f in frames)
    dof = max(n_obs + (3 * (F - 1) if baselines is not None else 0) - 6 * F, 1)
    chi2 = float(res.fun @ res.fun)
    J = res.jac.toarray() if hasattr(res.jac, "toarray") else res.jac
    cov_all = np.linalg.pinv(J.T @ J)
    cov = cov_all[:6 * F, :6 * F] * max(1.0, chi2 / dof)
    R, C = (np.stack(a) for a in zip(*(pose_of(poses, i) for i in range(F)), strict=True))
    rms = []
    for i, f in enumerate(frames):
        uv = projected(f, R[i], C[i], offsets)
        rms.append(float(np.sqrt(np.mean(np.sum((uv - f.uv) ** 2, axis=1)))) if len(uv)
                   else float("nan"))
    return StripFit(R=R, C=C, cov=cov, offsets_km=offsets, chi2=chi2, dof=dof,
                    rms_px=np.array(rms), n_shared=int(np.sum(seen > 1)),
                    success=bool(res.success))
