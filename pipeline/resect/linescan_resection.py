"""Line-scan resection: position and attitude corrections as polynomials in time.

A line-scan image has a pose per line; its navigation errors are smooth in time, so the fix
estimates corrections that are low-order polynomials of ``tau`` (-1..1 over the image): an
offset and a rate (degree 1) of the camera centre (MOON_ME, km) and of a rotation vector in
the instrument frame (rad), in the parameterisation of
:meth:`pipeline.geometry.linescan.LineScanCamera.with_corrections`. Gauss-Newton on the
pixel residuals of ground points (identified craters), with a zero-mean Gaussian prior on
each coefficient: along-track position and pitch are nearly the same correction seen from a
strip over smooth ground, and the prior keeps that direction bounded by what the navigation
knows. The covariance is the inverse of the information (data plus prior); the residuals'
chi-square is the integrity check.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

__all__ = ["LineScanFix", "resect_linescan"]


@dataclass
class LineScanFix:
    """The estimated corrections of a line-scan camera.

    Attributes
    ----------
    position_km, attitude_rad : ndarray, shape (degree + 1, 3)
        Polynomial coefficients (see ``LineScanCamera.with_corrections``).
    covariance : ndarray, shape (6 (degree + 1), 6 (degree + 1))
        Of ``params`` (position coefficients first, then attitude; km and rad).
    residuals_px : ndarray, shape (N, 2)
        Observed minus projected pixels at the estimate.
    chi2 : float
        Sum of squared residuals over ``sigma_px^2`` plus the prior's term
        ``sum (c / sigma_c)^2`` of the coefficients.
    dof : int
        ``2 N``: with the prior's pseudo-observations, as many as the measurements.
    p_value : float
        Of ``chi2`` under chi-square(dof): small values fail the integrity check.
    iterations : int
    converged : bool
    camera : object
        The corrected camera.
    """

    position_km: np.ndarray
    attitude_rad: np.ndarray
    covariance: np.ndarray
    residuals_px: np.ndarray
    chi2: float
    dof: int
    p_value: float
    iterations: int
    converged: bool
    camera: object = field(repr=False, default=None)

    @property
    def params(self) -> np.ndarray:
        """All coefficients, shape (6 (degree + 1),): position then attitude."""
        return np.concatenate([self.position_km.ravel(), self.attitude_rad.ravel()])

    @property
    def rms_px(self) -> float:
        """RMS of the residuals' 2-D lengths, px."""
        return float(np.sqrt(np.mean(np.sum(self.residuals_px**2, axis=1))))

    def __bool__(self) -> bool:
        return bool(self.converged and self.p_value > 1e-3)


def _split(p, k):
    return p[: 3 * k].reshape(k, 3), p[3 * k:].reshape(k, 3)


def resect_linescan(camera, X_world, uv_obs, *, sigma_px: float, degree: int = 1,
                    position_sigma_km: float, attitude_sigma_rad: float,
                    max_iter: int = 10, tol: float = 1e-6) -> LineScanFix:
    """Estimate a line-scan camera's polynomial position and attitude corrections.

    Parameters
    ----------
    camera : LineScanCamera
        The navigation's camera (its own corrections, if any, are replaced).
    X_world : array_like, shape (N, 3)
        Ground points, MOON_ME km.
    uv_obs : array_like, shape (N, 2)
        Their measured pixels.
    sigma_px : float
        Measurement noise per coordinate, px.
    degree : int, optional
        Degree of the polynomials (0: offsets; 1: offsets and rates).
    position_sigma_km, attitude_sigma_rad : float
        Prior sigma of each coefficient.
    max_iter : int, optional
    tol : float, optional
        Stop when the step is below ``tol`` times the prior sigmas.

    Returns
    -------
    LineScanFix
        Falsy when it did not converge or the residuals fail the chi-square test (p < 1e-3).
    """
    X = np.asarray(X_world, dtype=float).reshape(-1, 3)
    uv = np.asarray(uv_obs, dtype=float).reshape(-1, 2)
    if X.shape[0] != uv.shape[0] or X.shape[0] < 3:
        raise ValueError("need at least 3 points, with as many pixels as points")
    if not (sigma_px > 0 and position_sigma_km > 0 and attitude_sigma_rad > 0):
        raise ValueError("sigmas must be positive")
    k = int(degree) + 1
    prior_sigma = np.r_[np.full(3 * k, position_sigma_km), np.full(3 * k, attitude_sigma_rad)]
    step = 1e-3 * prior_sigma
    info_prior = np.diag(1.0 / prior_sigma**2)
    p = np.zeros(6 * k)

    hint = [None]

    def project(params):
        pos, att = _split(params, k)
        cam = camera.with_corrections(pos, att)
        got, ok = cam.ground_to_image(X, lines_hint=hint[0])
        return got, ok, cam

    converged = False
    iterations = 0
    while iterations < max_iter:
        iterations += 1
        got, ok, _ = project(p)
        if not ok.all():
            break
        hint[0] = got[:, 1]  # the Jacobian's cameras see the points within a line of here
        r = (uv - got).ravel()
        J = np.empty((r.size, p.size))
        for j in range(p.size):
            dp = np.zeros_like(p)
            dp[j] = step[j]
            plus, ok_p, _ = project(p + dp)
            minus, ok_m, _ = project(p - dp)
            if not (ok_p.all() and ok_m.all()):
                raise ValueError("a point left the image while the Jacobian was formed")
            J[:, j] = (plus - minus).ravel() / (2 * step[j])
        A = J.T @ J / sigma_px**2 + info_prior
        g = J.T @ r / sigma_px**2 - info_prior @ p
        delta = np.linalg.solve(A, g)
        p = p + delta
        if np.all(np.abs(delta) < tol * prior_sigma):
            converged = True
            break
    got, ok, cam = project(p)
    res = uv - got
    if ok.all():
        hint[0] = got[:, 1]
        J = np.empty((res.size, p.size))
        for j in range(p.size):
            dp = np.zeros_like(p)
            dp[j] = step[j]
            J[:, j] = (project(p + dp)[0] - project(p - dp)[0]).ravel() / (2 * step[j])
        cov = np.linalg.inv(J.T @ J / sigma_px**2 + info_prior)
    else:
        converged = False
        cov = np.full((p.size, p.size), np.nan)
    chi2 = float(np.nansum(res**2) / sigma_px**2 + p @ info_prior @ p)
    dof = 2 * X.shape[0]
    pos, att = _split(p, k)
    return LineScanFix(position_km=pos, attitude_rad=att, covariance=cov, residuals_px=res,
                       chi2=chi2, dof=dof, p_value=float(stats.chi2.sf(chi2, dof)),
                       iterations=iterations, converged=converged, camera=cam)
