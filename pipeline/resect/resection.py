"""Camera resection: robust absolute pose from 2D-3D crater correspondences, its covariance,
its Cramer-Rao bound and the integrity checks that decide whether a fix is declared.

Conventions (CONVENTIONS): ``X_cam = R X_world + t`` (``cam_from_world``), camera centre
``C = -R^T t``, kilometres, pixels with the centre of pixel [0, 0] at (0.5, 0.5). Image points
given here are *ideal pinhole* pixels (distortion already removed, see
:meth:`pipeline.geometry.camera.FrameCamera.undistort`) for the intrinsic matrix ``K``.

Pose uncertainties are expressed in the parameters ``(phi, C)``: ``phi`` (rad) is a rotation
vector perturbing the rotation on the left, ``R' = Exp(phi) R`` (i.e. in the camera frame), and
``C`` (km) is the camera centre in the world frame. The 6x6 covariances returned here are in
that order.

Pitfalls of ``pycolmap.estimate_and_refine_absolute_pose`` (4.x) handled here, each measured
in ``tests/pipeline/resect/test_resection.py``:

* its refinement (Ceres) stops on ``gradient_tolerance`` = 1.0 by default, an absolute
  tolerance that is reached too early when the coordinates are large; the points are moved to
  a local frame centred on their centroid and the tolerance is set to 1e-10;
* its covariance is ``(J^T J)^-1`` for residuals in pixels, i.e. for a 1 px noise: it is scaled
  here by the variance estimated from the residuals;
* its rotation block is in the tangent space of Ceres' ``EigenQuaternionManifold``
  (``q' = [cos|d|, sin|d| d/|d|] q``) whose angle is half the rotation angle: ``phi = 2 d``;
* its refinement uses a Cauchy loss of scale ``loss_function_scale`` (1 px by default), which
  down-weights inliers of a few pixels' noise (less efficient estimate, covariance too large):
  the scale is set to the inlier threshold, and the covariance reported is the Gauss-Newton
  one at the estimate (Monte Carlo: NEES 3.0 against 2.6 for pycolmap's own).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import pycolmap
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from pipeline.core.chisquare import chi2_sf

__all__ = [
    "PoseEstimate",
    "Check",
    "project_points",
    "reprojection_residuals",
    "reprojection_jacobian",
    "pose_information",
    "crlb_pose",
    "colmap_covariance_to_phi_center",
    "estimate_pose_pycolmap",
    "estimate_pose_opencv",
    "estimate_pose",
    "rotation_angle_deg",
    "hull_fraction",
    "integrity_checks",
    "bias_check",
    "point_covariance_px",
    "refine_pose_weighted",
    "refine_pose_with_bias",
    "whitened_system",
    "rim_centre_offset_px",
]


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of vectors (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"K must be a (3, 3) intrinsic matrix, got shape {K.shape}")
    return K


def _check_pairs(uv, X) -> tuple[np.ndarray, np.ndarray]:
    uv = np.asarray(uv, dtype=float)
    X = np.asarray(X, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must have shape (N, 2), got {uv.shape}")
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"X must have shape (N, 3), got {X.shape}")
    if len(uv) != len(X):
        raise ValueError(f"uv and X must have the same length, got {len(uv)} and {len(X)}")
    return uv, X


def _check_pose(R, t) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    if R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(f"R must be (3, 3) and t (3,), got {R.shape} and {t.shape}")
    return R, t


def _sigmas(sigma_px, n: int) -> np.ndarray:
    s = np.broadcast_to(np.asarray(sigma_px, dtype=float), (n,)).copy()
    if np.any(~(s > 0)):
        raise ValueError("sigma_px must be positive")
    return s


def project_points(K, R, t, X) -> tuple[np.ndarray, np.ndarray]:
    """Project world points with an ideal pinhole.

    Parameters
    ----------
    K : array_like, shape (3, 3)
        Intrinsic matrix, pixels.
    R, t : array_like, shapes (3, 3) and (3,)
        ``cam_from_world`` rotation and translation (km).
    X : array_like, shape (N, 3)
        World points, km.

    Returns
    -------
    uv : ndarray, shape (N, 2)
        Pixel coordinates.
    depth_km : ndarray, shape (N,)
        Depth along the boresight (positive in front of the camera).
    """
    K = _check_K(K)
    R, t = _check_pose(R, t)
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    Xc = X @ R.T + t
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = Xc[:, :2] / z[:, None]
    uv = xy @ K[:2, :2].T + K[:2, 2]
    return uv, z


def reprojection_residuals(uv, X, K, R, t) -> np.ndarray:
    """Observed minus projected pixel coordinates, shape (N, 2), pixels."""
    uv, X = _check_pairs(uv, X)
    return uv - project_points(K, R, t, X)[0]


def reprojection_jacobian(X, K, R, t) -> np.ndarray:
    """Jacobian of the projections with respect to the pose parameters ``(phi, C)``.

    Parameters
    ----------
    X : array_like, shape (N, 3)
        World points, km.
    K, R, t
        See :func:`project_points`.

    Returns
    -------
    J : ndarray, shape (N, 2, 6)
        ``d(u, v) / d(phi, C)``, pixels per radian and pixels per km, with
        ``R' = Exp(phi) R`` and ``C`` the camera centre in the world frame.
    """
    K = _check_K(K)
    R, t = _check_pose(R, t)
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    Xc = X @ R.T + t
    x, y, z = Xc.T
    fx, fy = K[0, 0], K[1, 1]
    s = K[0, 1]
    dpi = np.zeros((len(X), 2, 3))
    dpi[:, 0, 0] = fx / z
    dpi[:, 0, 1] = s / z
    dpi[:, 0, 2] = -(fx * x + s * y) / z**2
    dpi[:, 1, 1] = fy / z
    dpi[:, 1, 2] = -fy * y / z**2
    d_phi = -_skew(Xc)  # d Xc / d phi
    d_c = np.broadcast_to(-R, (len(X), 3, 3))  # d Xc / d C
    return np.concatenate([dpi @ d_phi, dpi @ d_c], axis=2)


def pose_information(X, K, R, t, *, sigma_px=1.0) -> np.ndarray:
    """Fisher information of the pose ``(phi, C)`` from N reprojections, shape (6, 6).

    Parameters
    ----------
    X, K, R, t
        See :func:`reprojection_jacobian`.
    sigma_px : float or array_like, shape (N,)
        Standard deviation of each image coordinate of each point (isotropic), pixels.
    """
    J = reprojection_jacobian(X, K, R, t)
    w = 1.0 / _sigmas(sigma_px, len(J)) ** 2
    return np.einsum("nki,nkj,n->ij", J, J, w)


def crlb_pose(X, K, R, t, *, sigma_px=1.0) -> np.ndarray:
    """Cramer-Rao bound of the pose ``(phi [rad], C [km])``, shape (6, 6).

    The inverse of :func:`pose_information` at the given pose; its lower-right 3x3 block is the
    bound of the camera-centre covariance (km^2) for that geometry and detection noise. Returns
    a matrix of ``inf`` when the information is singular.
    """
    info = pose_information(X, K, R, t, sigma_px=sigma_px)
    try:
        return np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.inf)


def colmap_covariance_to_phi_center(cov, R, t) -> np.ndarray:
    """Convert a pycolmap ``cam_from_world`` covariance into ``(phi, C)``.

    Parameters
    ----------
    cov : array_like, shape (6, 6)
        Covariance returned by ``pycolmap.estimate_and_refine_absolute_pose`` in
        (quaternion tangent ``d``, translation ``t``) order, for the frame the points were in.
    R, t : array_like, shapes (3, 3), (3,)
        The estimated ``cam_from_world`` in that same frame.

    Returns
    -------
    ndarray, shape (6, 6)
        Covariance of ``(phi, C)``: ``phi = 2 d`` (rad, left perturbation) and
        ``C = -R^T t`` (km), first order: ``dC = -R^T [t]x phi - R^T dt``.
    """
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (6, 6):
        raise ValueError(f"cov must be (6, 6), got {cov.shape}")
    R, t = _check_pose(R, t)
    A = np.zeros((6, 6))
    A[:3, :3] = 2.0 * np.eye(3)
    A[3:, :3] = -2.0 * R.T @ _skew(t)
    A[3:, 3:] = -R.T
    return A @ cov @ A.T


@dataclass
class PoseEstimate:
    """Result of a robust resection; falsy when it failed.

    Attributes
    ----------
    R : ndarray (3, 3)
        ``cam_from_world`` rotation (world frame of the input points, not the local one).
    t : ndarray (3,)
        ``cam_from_world`` translation, km.
    inliers : ndarray (N,) bool
    cov : ndarray (6, 6)
        Covariance of ``(phi [rad], C [km])``, scaled by the estimated noise variance.
    sigma_px : float
        Noise standard deviation estimated from the inlier residuals (unweighted), pixels.
    rms_px : float
        Inlier reprojection RMS per point, ``sqrt(mean(|r|^2))``, pixels.
    method : str
    time_s : float
    success : bool
    reason : str
        Why it failed, when it did.
    cov_colmap : ndarray (6, 6) or None
        pycolmap's covariance converted to ``(phi, C)`` and scaled by the estimated variance
        (its Cauchy loss makes it slightly larger than ``cov``), for comparison.
    """

    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    cov: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    sigma_px: float = float("nan")
    rms_px: float = float("nan")
    method: str = ""
    time_s: float = 0.0
    success: bool = False
    reason: str = ""
    cov_colmap: np.ndarray | None = None

    def __bool__(self) -> bool:
        return bool(self.success)

    @property
    def center_km(self) -> np.ndarray:
        """Camera centre ``C = -R^T t`` in the world frame, km, shape (3,)."""
        return -self.R.T @ self.t

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


def _finish(uv, X, K, R, t, inliers, cov_colmap, method, t0) -> PoseEstimate:
    """Residual statistics and the scaled covariance of an estimate.

    The reported covariance is the Gauss-Newton ``(J^T J)^-1`` at the estimate (no robust loss)
    times the estimated noise variance; pycolmap's own (converted, scaled) is kept beside it.
    """
    n = int(np.count_nonzero(inliers))
    r = reprojection_residuals(uv[inliers], X[inliers], K, R, t)
    ss = float(np.sum(r**2))
    dof = 2 * n - 6
    sigma = float(np.sqrt(ss / dof)) if dof > 0 else float("nan")
    info = pose_information(X[inliers], K, R, t, sigma_px=1.0)
    try:
        cov_raw = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        cov_raw = np.full((6, 6), np.inf)
    return PoseEstimate(
        R=R, t=t, inliers=inliers, cov=cov_raw * sigma**2, sigma_px=sigma,
        rms_px=float(np.sqrt(ss / max(n, 1))), method=method,
        time_s=time.perf_counter() - t0, success=True,
        cov_colmap=None if cov_colmap is None else cov_colmap * sigma**2,
    )


def _local_origin(X: np.ndarray, origin_km) -> np.ndarray:
    if origin_km is None:
        return np.median(X, axis=0)
    o = np.asarray(origin_km, dtype=float)
    if o.shape != (3,):
        raise ValueError(f"origin_km must have shape (3,), got {o.shape}")
    return o


def estimate_pose_pycolmap(
    uv, X, K, *, width: int, height: int, max_error_px: float = 4.0, min_inliers: int = 6,
    seed: int = 0, origin_km=None, gradient_tolerance: float = 1e-10,
    loss_scale_px: float | None = None, max_trials: int = 10000, confidence: float = 0.99999,
    min_inlier_ratio: float = 0.1,
) -> PoseEstimate:
    """Robust absolute pose with pycolmap's LO-RANSAC (P3P) and Ceres refinement.

    Parameters
    ----------
    uv : array_like, shape (N, 2)
        Ideal pinhole pixel coordinates of the detections.
    X : array_like, shape (N, 3)
        Matching world points, km (several rows may share a detection: candidates).
    K : array_like, shape (3, 3)
        Intrinsic matrix (zero skew).
    width, height : int
        Image size, pixels.
    max_error_px : float
        RANSAC inlier threshold on the reprojection error, pixels.
    min_inliers : int
        Fewer inliers than this is a failure.
    seed : int
        RANSAC random seed.
    origin_km : array_like, shape (3,), optional
        Origin of the local frame the estimation runs in (default: the median of ``X``).
    gradient_tolerance : float
        Ceres gradient tolerance of the refinement (pycolmap's default 1.0 stops early).
    loss_scale_px : float, optional
        Scale of the refinement's Cauchy loss (default ``max_error_px``).
    max_trials, confidence, min_inlier_ratio
        RANSAC options.

    Returns
    -------
    PoseEstimate
        Pose in the world frame of ``X``; covariance of ``(phi, C)`` scaled by the estimated
        noise variance; falsy with a reason when it failed.
    """
    t0 = time.perf_counter()
    uv, X = _check_pairs(uv, X)
    K = _check_K(K)
    if len(uv) < max(4, min_inliers):
        return PoseEstimate(method="pycolmap", reason=f"only {len(uv)} correspondences")
    o = _local_origin(X, origin_km)
    cam = pycolmap.Camera(
        model="PINHOLE", width=int(width), height=int(height),
        params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
    )
    eo = pycolmap.AbsolutePoseEstimationOptions()
    eo.ransac.max_error = float(max_error_px)
    eo.ransac.random_seed = int(seed)
    eo.ransac.max_num_trials = int(max_trials)
    eo.ransac.confidence = float(confidence)
    eo.ransac.min_inlier_ratio = float(min_inlier_ratio)
    ro = pycolmap.AbsolutePoseRefinementOptions()
    ro.gradient_tolerance = float(gradient_tolerance)
    ro.loss_function_scale = float(max_error_px if loss_scale_px is None else loss_scale_px)
    res = pycolmap.estimate_and_refine_absolute_pose(
        np.ascontiguousarray(uv), np.ascontiguousarray(X - o), cam, eo, ro,
        return_covariance=True,
    )
    if res is None:
        return PoseEstimate(method="pycolmap", reason="RANSAC found no pose",
                            time_s=time.perf_counter() - t0)
    R = np.asarray(res["cam_from_world"].rotation.matrix(), dtype=float)
    t_loc = np.asarray(res["cam_from_world"].translation, dtype=float).reshape(3)
    inliers = np.asarray(res["inlier_mask"], dtype=bool).reshape(-1)
    if inliers.sum() < min_inliers:
        return PoseEstimate(method="pycolmap", inliers=inliers,
                            reason=f"{int(inliers.sum())} inliers < {min_inliers}",
                            time_s=time.perf_counter() - t0)
    cov_raw = colmap_covariance_to_phi_center(res["covariance"], R, t_loc)
    t = t_loc - R @ o
    return _finish(uv, X, K, R, t, inliers, cov_raw, "pycolmap", t0)


def estimate_pose_opencv(
    uv, X, K, *, width: int | None = None, height: int | None = None,
    max_error_px: float = 4.0, min_inliers: int = 6, seed: int = 0, origin_km=None,
    method: str = "usac_magsac", max_trials: int = 10000, confidence: float = 0.99999,
    min_inlier_ratio: float | None = None,
) -> PoseEstimate:
    """Baseline: OpenCV ``solvePnPRansac`` (USAC or classic RANSAC) and ``solvePnPRefineLM``.

    Parameters are those of :func:`estimate_pose_pycolmap`; ``method`` is ``"usac_magsac"``,
    ``"usac_default"`` or ``"ransac"`` (P3P minimal solver, EPnP on the inliers). The
    covariance is ``(J^T J)^-1`` at the refined pose scaled by the estimated noise variance;
    ``min_inlier_ratio`` is accepted for a common signature and not used.
    """
    t0 = time.perf_counter()
    uv, X = _check_pairs(uv, X)
    K = _check_K(K)
    if len(uv) < max(4, min_inliers):
        return PoseEstimate(method=f"opencv-{method}", reason=f"only {len(uv)} correspondences")
    o = _local_origin(X, origin_km)
    flags = {"usac_magsac": cv2.USAC_MAGSAC, "usac_default": cv2.USAC_DEFAULT,
             "ransac": cv2.SOLVEPNP_P3P}
    if method not in flags:
        raise ValueError(f"method must be one of {sorted(flags)}, got {method!r}")
    cv2.setRNGSeed(int(seed))
    obj = np.ascontiguousarray(X - o)
    img = np.ascontiguousarray(uv)
    if method == "ransac":
        ok, rvec, tvec, idx = cv2.solvePnPRansac(
            obj, img, K, None, iterationsCount=int(max_trials),
            reprojectionError=float(max_error_px), confidence=float(confidence),
            flags=cv2.SOLVEPNP_P3P,
        )
    else:
        params = cv2.UsacParams()
        params.sampler = cv2.SAMPLING_UNIFORM
        params.score = cv2.SCORE_METHOD_MAGSAC if method == "usac_magsac" else \
            cv2.SCORE_METHOD_MSAC
        params.threshold = float(max_error_px)
        params.confidence = float(confidence)
        params.maxIterations = int(max_trials)
        params.loMethod = cv2.LOCAL_OPTIM_SIGMA if method == "usac_magsac" else \
            cv2.LOCAL_OPTIM_INNER_LO
        params.randomGeneratorState = int(seed) & 0x7FFFFFFF
        ok, _, rvec, tvec, idx = cv2.solvePnPRansac(obj, img, K, None, params=params)
    if not ok or idx is None or len(idx) < min_inliers:
        n = 0 if idx is None else len(idx)
        return PoseEstimate(method=f"opencv-{method}", reason=f"RANSAC failed ({n} inliers)",
                            time_s=time.perf_counter() - t0)
    inliers = np.zeros(len(uv), bool)
    inliers[np.asarray(idx).reshape(-1)] = True
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-12)
    for _ in range(5):  # refine on the inliers, re-select them at the refined pose, repeat
        rvec, tvec = cv2.solvePnPRefineLM(obj[inliers], img[inliers], K, None, rvec, tvec,
                                          criteria=crit)
        R = cv2.Rodrigues(rvec)[0]
        t_loc = tvec.reshape(3)
        r = np.linalg.norm(reprojection_residuals(img, obj, K, R, t_loc), axis=1)
        new = r <= max_error_px
        if np.array_equal(new, inliers) or new.sum() < min_inliers:
            inliers = new
            break
        inliers = new
    if inliers.sum() < min_inliers:
        return PoseEstimate(method=f"opencv-{method}", inliers=inliers,
                            reason=f"{int(inliers.sum())} inliers < {min_inliers}",
                            time_s=time.perf_counter() - t0)
    t = t_loc - R @ o
    return _finish(uv, X, K, R, t, inliers, None, f"opencv-{method}", t0)


def estimate_pose(uv, X, K, *, method: str = "pycolmap", **kwargs) -> PoseEstimate:
    """Dispatch to :func:`estimate_pose_pycolmap` or :func:`estimate_pose_opencv`.

    ``method`` is ``"pycolmap"`` or ``"opencv-<usac_magsac|usac_default|ransac>"``.
    """
    if method == "pycolmap":
        return estimate_pose_pycolmap(uv, X, K, **kwargs)
    if method.startswith("opencv-"):
        return estimate_pose_opencv(uv, X, K, method=method[len("opencv-"):], **kwargs)
    raise ValueError(f"unknown resection method {method!r}")


def rotation_angle_deg(R_a, R_b) -> float:
    """Angle of the rotation ``R_a R_b^T``, degrees."""
    R_a, _ = _check_pose(R_a, np.zeros(3))
    R_b, _ = _check_pose(R_b, np.zeros(3))
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(R_a @ R_b.T).as_rotvec())))


def hull_fraction(uv, *, width: float, height: float) -> float:
    """Area of the convex hull of image points over the image area (0 when degenerate)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    if len(uv) < 3:
        return 0.0
    try:
        return float(ConvexHull(uv).volume / (float(width) * float(height)))
    except QhullError:
        return 0.0


@dataclass(frozen=True)
class Check:
    """One integrity check: its value, the threshold it is compared with, and the verdict."""

    name: str
    value: float
    threshold: float
    passed: bool
    note: str = ""

    def to_dict(self) -> dict:
        return {"value": _jsonable_float(self.value), "threshold": _jsonable_float(self.threshold),
                "passed": bool(self.passed), "note": self.note}


def _jsonable_float(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def integrity_checks(
    est: PoseEstimate, uv, X, K, *, width: float, height: float, sigma_px=1.0,
    prior_center_km=None, prior_position_sigma_km: float | None = None, prior_R=None,
    prior_attitude_sigma_deg: float | None = None, min_inliers: int = 8,
    min_hull_fraction: float = 0.05, chi2_alpha: float = 1e-4,
    prior_alpha: float = 1e-4, max_position_sigma_km: float = 5.0,
    max_condition: float = 1e10, cov_px=None, bias_px=None,
) -> list[Check]:
    """Integrity checks of a resection; a fix is declared only when all pass.

    Parameters
    ----------
    est : PoseEstimate
        The estimate (its inliers index ``uv`` and ``X``).
    uv, X, K
        The correspondences it was estimated from (ideal pixels, km) and the intrinsics.
    width, height : float
        Image size, pixels.
    sigma_px : float or array_like (N,)
        Expected detection noise per image coordinate, pixels.
    prior_center_km, prior_position_sigma_km
        Prior camera centre (3,) km and its isotropic standard deviation, km.
    prior_R, prior_attitude_sigma_deg
        Prior ``cam_from_world`` rotation and its isotropic standard deviation per axis, deg.
    min_inliers : int
    min_hull_fraction : float
        Minimum convex-hull area of the inliers as a fraction of the image.
    chi2_alpha : float
        The residuals fail when ``P(chi2_{2n-6} >= sum (r/sigma)^2) < chi2_alpha``.
    prior_alpha : float
        The prior agreement fails when the Mahalanobis distance has a p-value below this
        (3 dof for the position with prior + fix covariance, 3 dof for the attitude).
    max_position_sigma_km : float
        Largest acceptable standard deviation of the position along any direction.
    max_condition : float
        Largest acceptable condition number of the information matrix with its columns scaled
        to unit norm (radians vs kilometres).
    cov_px : array_like (N, 2, 2), optional
        Full image covariance of each correspondence (:func:`point_covariance_px`); when
        given it replaces ``sigma_px`` in the chi2 and conditioning checks.
    bias_px : array_like (2,), optional
        A common image bias estimated with the pose (:func:`refine_pose_with_bias`): the
        residuals of the chi2 test are taken after removing it (``2n - 8`` dof).

    Returns
    -------
    list of Check
        ``inliers``, ``spread``, ``residuals_chi2``, ``prior_position``, ``prior_attitude``,
        ``position_sigma``, ``conditioning`` (the prior checks only when a prior is given).
    """
    uv, X = _check_pairs(uv, X)
    checks: list[Check] = []
    inl = est.inliers if len(est.inliers) == len(uv) else np.zeros(len(uv), bool)
    n = int(inl.sum())
    checks.append(Check("inliers", n, min_inliers, n >= min_inliers))
    hf = hull_fraction(uv[inl], width=width, height=height)
    checks.append(Check("spread", hf, min_hull_fraction, hf >= min_hull_fraction,
                        "convex hull area of the inliers / image area"))
    sig = _sigmas(sigma_px, len(uv))[inl]
    dof = 2 * n - 6
    if cov_px is not None:
        cov_px = np.asarray(cov_px, float)
        if cov_px.shape != (len(uv), 2, 2):
            raise ValueError(f"cov_px must be ({len(uv)}, 2, 2), got {cov_px.shape}")
    if bias_px is not None:
        dof -= 2
    if n and dof > 0:
        r = reprojection_residuals(uv[inl], X[inl], K, est.R, est.t)
        if bias_px is not None:
            r = r - np.asarray(bias_px, float).reshape(1, 2)
        if cov_px is None:
            chi2 = float(np.sum((r / sig[:, None]) ** 2))
        else:
            chi2 = float(np.einsum("ni,nij,nj->", r, np.linalg.inv(cov_px[inl]), r))
        p = float(chi2_sf(chi2, dof))
    else:
        chi2, p = float("nan"), 0.0
    checks.append(Check("residuals_chi2", p, chi2_alpha, p >= chi2_alpha,
                        f"p-value of chi2={chi2:.1f} with {dof} dof"))
    cov_c = est.cov[3:, 3:]
    if prior_center_km is not None and prior_position_sigma_km is not None:
        d = est.center_km - np.asarray(prior_center_km, dtype=float)
        S = cov_c + np.eye(3) * float(prior_position_sigma_km) ** 2
        try:
            m2 = float(d @ np.linalg.solve(S, d))
        except np.linalg.LinAlgError:
            m2 = float("inf")
        p = float(chi2_sf(m2, 3))
        checks.append(Check("prior_position", p, prior_alpha, p >= prior_alpha,
                            f"p-value of Mahalanobis^2={m2:.2f} (3 dof), "
                            f"|d|={np.linalg.norm(d):.3f} km"))
    if prior_R is not None and prior_attitude_sigma_deg is not None:
        ang = rotation_angle_deg(est.R, prior_R)
        m2 = (ang / float(prior_attitude_sigma_deg)) ** 2
        p = float(chi2_sf(m2, 3))
        checks.append(Check("prior_attitude", p, prior_alpha, p >= prior_alpha,
                            f"p-value of (angle/sigma)^2 (3 dof), angle={ang:.4f} deg"))
    with np.errstate(invalid="ignore"):
        ev = np.linalg.eigvalsh(cov_c) if np.all(np.isfinite(cov_c)) else np.array([np.inf])
    smax = float(np.sqrt(max(ev.max(), 0.0)))
    checks.append(Check("position_sigma", smax, max_position_sigma_km,
                        smax <= max_position_sigma_km, "largest position sigma, km"))
    if n >= 3:
        if cov_px is None:
            J = reprojection_jacobian(X[inl], K, est.R, est.t).reshape(-1, 6)
            J = J / np.repeat(sig, 2)[:, None]
        else:
            J = whitened_system(uv[inl], X[inl], K, est.R, est.t, cov_px[inl])[1]
        Js = J / np.linalg.norm(J, axis=0)
        cond = float(np.linalg.cond(Js))
    else:
        cond = float("inf")
    checks.append(Check("conditioning", cond, max_condition, cond <= max_condition,
                        "condition number of the column-scaled weighted Jacobian"))
    return checks


def bias_check(bias_px, cov_bias_px2, *, bias_sigma_px: float,
               alpha: float = 1e-4) -> Check:
    """Is the common image bias estimated with the pose inside its prior?

    Parameters
    ----------
    bias_px : array_like (2,)
        Estimated common bias (detected minus projected), pixels.
    cov_bias_px2 : array_like (2, 2)
        Its posterior covariance, pixels^2.
    bias_sigma_px : float
        The prior standard deviation per component, pixels.
    alpha : float
        Fails when the p-value of ``b^T M^-1 b`` (2 dof) is below this, with ``M`` the
        covariance of the estimate under the prior, ``bias_sigma^2 I - cov_bias`` (the
        shrinkage of a Gaussian posterior mean), floored at ``cov_bias``.

    Returns
    -------
    Check
        ``bias``: a systematic offset larger than the noise model allows means the covariance
        does not cover the error, so no fix is declared.
    """
    b = np.asarray(bias_px, float).reshape(2)
    Cb = np.asarray(cov_bias_px2, float).reshape(2, 2)
    M = float(bias_sigma_px) ** 2 * np.eye(2) - Cb
    if np.any(np.linalg.eigvalsh(M) <= 0):
        M = Cb
    m2 = float(b @ np.linalg.solve(M, b))
    p = float(chi2_sf(m2, 2))
    return Check("bias", p, alpha, p >= alpha,
                 f"p-value of the common bias ({b[0]:.2f}, {b[1]:.2f}) px, "
                 f"Mahalanobis^2={m2:.2f} (2 dof), prior sigma {bias_sigma_px:g} px")


def point_covariance_px(X, K, R, t, *, sigma_px=1.0, sigma_xy_km=0.0,
                        sigma_h_km=0.0) -> np.ndarray:
    """Image covariance of each correspondence: detection noise plus catalogue position error.

    Parameters
    ----------
    X : array_like (N, 3)
        World points, km.
    K, R, t
        Intrinsics and ``cam_from_world`` pose at which the errors are propagated.
    sigma_px : float or array_like (N,)
        Detection noise per image coordinate, pixels.
    sigma_xy_km : float or array_like (N,)
        Horizontal (along the surface) standard deviation of each catalogue centre, km.
    sigma_h_km : float or array_like (N,)
        Vertical (radial) standard deviation of each catalogue centre, km (the height of the
        point a detected rim-ellipse centre belongs to: floor, rim or surface).

    Returns
    -------
    ndarray (N, 2, 2)
        ``sigma_px^2 I + J_X S_X J_X^T`` with ``J_X = d(u, v)/dX``, pixels^2.
    """
    K = _check_K(K)
    R, t = _check_pose(R, t)
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    n = len(X)
    Xc = X @ R.T + t
    x, y, z = Xc.T
    dpi = np.zeros((n, 2, 3))
    dpi[:, 0, 0] = K[0, 0] / z
    dpi[:, 0, 1] = K[0, 1] / z
    dpi[:, 0, 2] = -(K[0, 0] * x + K[0, 1] * y) / z**2
    dpi[:, 1, 1] = K[1, 1] / z
    dpi[:, 1, 2] = -K[1, 1] * y / z**2
    Jx = dpi @ R
    up = X / np.linalg.norm(X, axis=1, keepdims=True)
    sxy = np.broadcast_to(np.asarray(sigma_xy_km, float), (n,))
    sh = np.broadcast_to(np.asarray(sigma_h_km, float), (n,))
    nn = np.einsum("ni,nj->nij", up, up)
    Sx = sh[:, None, None] ** 2 * nn + sxy[:, None, None] ** 2 * (np.eye(3) - nn)
    sp = _sigmas(sigma_px, n)
    return Jx @ Sx @ np.transpose(Jx, (0, 2, 1)) + sp[:, None, None] ** 2 * np.eye(2)


def whitened_system(uv, X, K, R, t, cov_px):
    """Whitened residuals (2N,) and Jacobian (2N, 6) of ``(phi, C)`` for image covariances
    ``cov_px`` (N, 2, 2): ``r^T r`` is the chi2, ``(J^T J)^-1`` the covariance (or CRLB)."""
    L = np.linalg.cholesky(np.linalg.inv(cov_px))  # W = L L^T, whitening by L^T
    r = reprojection_residuals(uv, X, K, R, t)
    J = reprojection_jacobian(X, K, R, t)
    Lt = np.transpose(L, (0, 2, 1))
    return np.einsum("nij,nj->ni", Lt, r).reshape(-1), (Lt @ J).reshape(-1, 6)


def refine_pose_weighted(uv, X, K, R, t, cov_px, *, n_iter: int = 10,
                         tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Weighted Gauss-Newton refinement of a pose (the ML estimate under ``cov_px``).

    Parameters
    ----------
    uv : (N, 2); X : (N, 3); K : (3, 3); R, t : starting ``cam_from_world``
    cov_px : (N, 2, 2)
        Covariance of each correspondence in the image (:func:`point_covariance_px`).
    n_iter : int
    tol : float
        Stop when the step (rad, km) is smaller than this.

    Returns
    -------
    R, t : refined pose
    cov : ndarray (6, 6)
        ``(J^T W J)^-1`` of ``(phi, C)`` at the solution (not scaled).
    chi2 : float
        ``sum r^T cov_px^-1 r`` at the solution.
    """
    uv, X = _check_pairs(uv, X)
    R, t = _check_pose(R, t)
    cov_px = np.asarray(cov_px, float)
    if cov_px.shape != (len(uv), 2, 2):
        raise ValueError(f"cov_px must be ({len(uv)}, 2, 2), got {cov_px.shape}")
    C = -R.T @ t
    o = np.median(X, axis=0)  # local frame: the step in C is well scaled
    Xl = X - o
    Cl = C - o
    for _ in range(n_iter):
        r, J = whitened_system(uv, Xl, K, R, -R @ Cl, cov_px)
        # r = observed - projected and d(projected) = J d: r(d) = r - J d, least squares
        step, *_ = np.linalg.lstsq(J, r, rcond=None)
        R = Rotation.from_rotvec(step[:3]).as_matrix() @ R
        Cl = Cl + step[3:]
        if np.max(np.abs(step)) < tol:
            break
    r, J = whitened_system(uv, Xl, K, R, -R @ Cl, cov_px)
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    C = Cl + o
    return R, -R @ C, cov, float(r @ r)


def _height_columns(X, K, R, t) -> np.ndarray:
    """d(u, v) / d(h) of each point moved along its local vertical, (N, 2), px per km."""
    Xc = X @ R.T + t
    x, y, z = Xc.T
    dpi = np.zeros((len(X), 2, 3))
    dpi[:, 0, 0] = K[0, 0] / z
    dpi[:, 0, 1] = K[0, 1] / z
    dpi[:, 0, 2] = -(K[0, 0] * x + K[0, 1] * y) / z**2
    dpi[:, 1, 1] = K[1, 1] / z
    dpi[:, 1, 2] = -K[1, 1] * y / z**2
    return np.einsum("nij,nj->ni", dpi @ R, X / np.linalg.norm(X, axis=1, keepdims=True))


def refine_pose_with_bias(uv, X, K, R, t, cov_px, *, bias_sigma_px: float,
                          height_sigma_km: float = 0.0, n_iter: int = 15, tol: float = 1e-10):
    """Weighted Gauss-Newton refinement with common systematic errors as nuisances.

    Every detection is modelled as ``uv_i = pi(X_i + h up_i) + b + e_i`` with
    ``e_i ~ N(0, cov_px_i)``, one image-plane 2-vector ``b`` shared by all points
    (prior ``N(0, bias_sigma_px^2 I)``: a systematic centre offset common to the frame, from
    the detector's shading at low Sun, the interior orientation or the reference pose) and one
    height ``h`` shared by all catalogue centres (prior ``N(0, height_sigma_km^2)``: the rim
    plane a detected ellipse centre belongs to against the catalogue's DEM height; equivalent
    to a common altitude error). It is the ML estimate under the full, correlated noise
    covariance: a common error does not average out over the points, and the marginal pose
    covariance returned here says so (both are nearly degenerate with the camera position).

    Parameters
    ----------
    uv : (N, 2) ideal pixels; X : (N, 3) km (MOON_ME, origin the Moon's centre)
    K : (3, 3); R, t : starting ``cam_from_world``
    cov_px : (N, 2, 2)
        Covariance of each correspondence (:func:`point_covariance_px`), pixels^2.
    bias_sigma_px : float
        Prior standard deviation of each component of the common bias, pixels (0: no bias
        term, ``b`` stays 0 and its rows of ``cov`` are zero).
    height_sigma_km : float
        Prior standard deviation of the common height, km (0: no height term). At least one
        of the two must be positive (both 0 is :func:`refine_pose_weighted`).
    n_iter : int
    tol : float
        Stop when the step (rad, km, px) is smaller than this.

    Returns
    -------
    R, t : refined pose
    nuisance : ndarray (3,)
        Estimated ``(b_u, b_v)`` (detected minus projected, pixels) and ``h`` (km; 0 when not
        estimated).
    cov : ndarray (9, 9)
        ``(J^T W J + prior)^-1`` of ``(phi, C, b, h)`` (not scaled); its 6x6 block is the pose
        covariance with the nuisances marginalised (the ``h`` row is zero when not estimated).
    chi2 : float
        Data plus prior terms at the solution (``2N - 6`` degrees of freedom).
    """
    uv, X = _check_pairs(uv, X)
    R, t = _check_pose(R, t)
    sb, sh = float(bias_sigma_px), float(height_sigma_km)
    if not (sb >= 0 and sh >= 0 and sb + sh > 0):
        raise ValueError(f"bias_sigma_px and height_sigma_km must be >= 0, one of them > 0, "
                         f"got {sb}, {sh}")
    cov_px = np.asarray(cov_px, float)
    if cov_px.shape != (len(uv), 2, 2):
        raise ValueError(f"cov_px must be ({len(uv)}, 2, 2), got {cov_px.shape}")
    n = len(uv)
    o = np.median(X, axis=0)
    Cl = -R.T @ t - o
    up = X / np.linalg.norm(X, axis=1, keepdims=True)
    q = np.zeros(3)  # b_u, b_v, h
    act = np.array([sb > 0, sb > 0, sh > 0])  # the nuisances estimated
    npar = 6 + int(act.sum())
    Lt = np.transpose(np.linalg.cholesky(np.linalg.inv(cov_px)), (0, 2, 1))
    scale = np.array([sb, sb, sh])[act]
    prior_J = np.zeros((npar - 6, npar))
    prior_J[:, 6:] = np.diag(1.0 / scale)

    def system(R, Cl, q):
        Xh = X - o + q[2] * up
        tl = -R @ Cl
        r = reprojection_residuals(uv, Xh, K, R, tl) - q[:2]
        J = [reprojection_jacobian(Xh, K, R, tl)]
        if sb > 0:
            J.append(np.broadcast_to(np.eye(2), (n, 2, 2)))
        if sh > 0:
            J.append(_height_columns(Xh + o, K, R, -R @ (Cl + o))[:, :, None])
        J = np.concatenate(J, axis=2)
        rw = np.einsum("nij,nj->ni", Lt, r).reshape(-1)
        Jw = (Lt @ J).reshape(-1, npar)
        return np.concatenate([rw, -q[act] / scale]), np.vstack([Jw, prior_J])

    for _ in range(n_iter):
        r, J = system(R, Cl, q)
        step, *_ = np.linalg.lstsq(J, r, rcond=None)
        R = Rotation.from_rotvec(step[:3]).as_matrix() @ R
        Cl = Cl + step[3:6]
        q[act] += step[6:]
        if np.max(np.abs(step)) < tol:
            break
    r, J = system(R, Cl, q)
    cov = np.zeros((9, 9))
    keep = np.r_[np.ones(6, bool), act]
    try:
        cov[np.ix_(keep, keep)] = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov[:] = np.inf
    C = Cl + o
    return R, -R @ C, q.copy(), cov, float(r @ r)


def rim_centre_offset_px(X, diameter_km, K, R, t) -> np.ndarray:
    """Offset of a crater's apparent (rim-ellipse) centre from the projection of its centre.

    A detector fits an ellipse to the rim; the centre of the image of a circle is not the
    image of the circle's centre (perspective), by an amount that grows with ``(D / range)^2``
    and with the angle off the boresight. The rim is the circle of diameter ``D`` centred on
    ``X`` in the local horizontal plane (normal ``X / |X|``); its image is the conic
    ``C = H^-T Q H^-1`` with ``H = K [R e1, R e2, R X + t]`` and ``Q = diag(1, 1, -r^2)``, whose
    centre is the pole of the line at infinity, ``H Q^-1 H^T (0, 0, 1)``.

    Parameters
    ----------
    X : array_like (N, 3)
        Rim-circle centres, km (MOON_ME, origin the Moon's centre).
    diameter_km : array_like (N,)
        Rim diameters, km.
    K : (3, 3); R, t
        Intrinsics and ``cam_from_world`` pose (km).

    Returns
    -------
    ndarray (N, 2)
        Ellipse centre minus projected centre, ideal pixels (measured against the simulator's
        fitted rim ellipses: 5.6 -> 0.9 px RMS for D > 60 km, 3.0 -> 0.65 px for 30-60 km;
        ``docs/resect.md``).
    """
    K = _check_K(K)
    R, t = _check_pose(R, t)
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    d = np.broadcast_to(np.asarray(diameter_km, dtype=float), (len(X),))
    up = X / np.linalg.norm(X, axis=1, keepdims=True)
    ref = np.where(np.abs(up[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(up, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(up, e1)
    H = K @ np.stack([e1 @ R.T, e2 @ R.T, X @ R.T + t], axis=2)  # columns per point
    r2 = (0.5 * d) ** 2
    # H diag(r^2, r^2, -1) H^T e3 (Q^-1 up to scale), i.e. r^2 (h1 h1_3 + h2 h2_3) - h3 h3_3
    c = r2[:, None] * (H[:, :, 0] * H[:, 2:3, 0] + H[:, :, 1] * H[:, 2:3, 1]) \
        - H[:, :, 2] * H[:, 2:3, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        centre = c[:, :2] / c[:, 2:3]
        proj = H[:, :2, 2] / H[:, 2:3, 2]
    return centre - proj
