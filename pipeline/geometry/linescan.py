"""Line-scan (pushbroom) cameras: one detector line, a time per image line, a moving pose.

A line-scan image is built line by line while the spacecraft moves: image line ``v`` is
exposed at ``et(v) = et_start + line_rate * v_full`` (``v_full`` the continuous line of the
full, uncropped image, 0 at the top edge of its first line), and its pixels look along the
detector line from the position and attitude of that instant. This is ISIS's
``LineScanCameraDetectorMap`` (time at the line's top edge plus ``(line - 0.5)`` line times)
with its ``CameraFocalPlaneMap`` (affine detector -> focal plane, ``TRANSX``/``TRANSY``) and
the distortion of the instrument; positions and attitudes are interpolated from the cube's
SPICE caches as ISIS reads them (:class:`PositionCache`, :class:`RotationCache`).

Conventions (``docs/linescan.md``):

* Pixels ``(u, v)`` as everywhere in the project: continuous, origin at the top-left corner of
  the cube's first pixel; ISIS's 1-based ``(sample, line) = (u + 0.5, v + 0.5)``.
* The cube may be a crop or a reduction of the full detector image: ``alpha`` maps the cube's
  ``(u, v)`` to the full image's ``(u_full, v_full)`` as ISIS's AlphaCube does.
* World frame MOON_ME, km; the caches are J2000 (positions relative to the Moon's centre,
  rotations J2000 -> frame, SPICE's quaternions, scalar first).
* Ground -> image solves for the time at which the point lies on the detector line (a
  bracketed root of the along-track focal-plane offset): each point converges or is NaN.

Differences from the frame cameras (:mod:`pipeline.geometry.camera`): there is no single
:class:`~pipeline.geometry.camera.Pose`; :meth:`LineScanCamera.project_world` and
:meth:`LineScanCamera.rays_world` take no pose (the trajectory is the camera's own), and
:meth:`LineScanCamera.pose_at_line` gives the instantaneous frame of one line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.geometry.camera import Pose, intersect_dem, intersect_sphere
from pipeline.geometry.selenography import R_MOON_KM

__all__ = [
    "PositionCache",
    "RotationCache",
    "LineScanDetector",
    "LineScanCamera",
    "PushFrameBand",
    "PushFrameCamera",
    "hermite_interpolate",
    "lagrange_interpolate",
    "slerp_matrices",
    "photometric_angles",
]

_KINDS = ("linear", "hermite", "lagrange", "polynomial")


def _times(et) -> np.ndarray:
    return np.atleast_1d(np.asarray(et, dtype=float)).reshape(-1)


def _interval(t_rec: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index i of the record interval [t_i, t_i+1] holding t (the end ones outside)."""
    return np.clip(np.searchsorted(t_rec, t, side="right") - 1, 0, t_rec.size - 2)


def hermite_interpolate(t_rec, values, derivs, t) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise cubic Hermite interpolation through values and their time derivatives.

    On each record interval the cubic matches both ends' value and derivative (ISIS's
    ``HermiteSpline`` position cache, ALE's spline of states with velocities).

    Parameters
    ----------
    t_rec : array_like, shape (N,)
        Record times, s (increasing, N >= 2).
    values, derivs : array_like, shape (N, K)
        Values (e.g. km) and their derivatives (km/s) at the records.
    t : array_like, shape (M,)
        Times, s; outside the records the end intervals' cubics are used.

    Returns
    -------
    value : ndarray, shape (M, K)
    deriv : ndarray, shape (M, K)
        The interpolant and its time derivative.
    """
    tr = np.asarray(t_rec, dtype=float)
    p = np.asarray(values, dtype=float).reshape(tr.size, -1)
    dp = np.asarray(derivs, dtype=float).reshape(tr.size, -1)
    t = _times(t)
    i = _interval(tr, t)
    h = (tr[i + 1] - tr[i])[:, None]
    s = ((t - tr[i])[:, None]) / h
    s2, s3 = s * s, s * s * s
    h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
    val = h00 * p[i] + h10 * h * dp[i] + h01 * p[i + 1] + h11 * h * dp[i + 1]
    d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s
    der = (d00 * p[i] + d01 * p[i + 1]) / h + d10 * dp[i] + d11 * dp[i + 1]
    return val, der


def lagrange_interpolate(t_rec, values, t, *, order: int = 8) -> np.ndarray:
    """Lagrange interpolation on the ``order`` records nearest each time (ALE's ``LAGRANGE``).

    Parameters
    ----------
    t_rec : array_like, shape (N,)
        Record times, s (increasing).
    values : array_like, shape (N, K)
    t : array_like, shape (M,)
    order : int, optional
        Points per interpolant (at most N).

    Returns
    -------
    ndarray, shape (M, K)
    """
    tr = np.asarray(t_rec, dtype=float)
    v = np.asarray(values, dtype=float).reshape(tr.size, -1)
    t = _times(t)
    n = min(int(order), tr.size)
    if n < 2:
        raise ValueError("Lagrange interpolation needs at least 2 records")
    centre = np.searchsorted(tr, t)
    first = np.clip(centre - n // 2, 0, tr.size - n)
    idx = first[:, None] + np.arange(n)[None, :]  # (M, n)
    tn = tr[idx]
    out = np.zeros((t.size, v.shape[1]))
    for j in range(n):
        w = np.ones(t.size)
        for m in range(n):
            if m != j:
                w *= (t - tn[:, m]) / (tn[:, j] - tn[:, m])
        out += w[:, None] * v[idx[:, j]]
    return out


def slerp_matrices(t_rec, quaternions, t) -> np.ndarray:
    """Rotation matrices at times ``t`` from quaternion records, spherically interpolated.

    Between two records the rotation turns at a constant rate about one axis
    (``M(t) = exp(w log(M_{i+1} M_i^T)) M_i`` with ``w = (t - t_i) / (t_{i+1} - t_i)``), as
    ISIS's ``SpiceRotation`` memory cache does; outside the records the end interval's rate
    is continued.

    Parameters
    ----------
    t_rec : array_like, shape (N,)
        Record times, s.
    quaternions : array_like, shape (N, 4)
        SPICE quaternions (scalar first); ``M(q)`` is SPICE's ``q2m`` (``X_frame = M X_ref``).
    t : array_like, shape (M,)

    Returns
    -------
    ndarray, shape (M, 3, 3)
    """
    tr = np.asarray(t_rec, dtype=float).reshape(-1)
    q = np.asarray(quaternions, dtype=float).reshape(tr.size, 4)
    return _slerp(tr, *_slerp_tables(q), _times(t))


def _slerp_tables(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Record matrices (N, 3, 3) and the rotation vector of each interval (N - 1, 3)."""
    rots = Rotation.from_quat(q[:, [1, 2, 3, 0]])
    steps = (rots[1:] * rots[:-1].inv()).as_rotvec() if len(rots) > 1 else np.zeros((0, 3))
    return rots.as_matrix(), steps


def _slerp(tr, mats, steps, t) -> np.ndarray:
    if tr.size == 1:
        return np.broadcast_to(mats[0], (t.size, 3, 3)).copy()
    i = _interval(tr, t)
    w = (t - tr[i]) / (tr[i + 1] - tr[i])
    return _rodrigues(w[:, None] * steps[i]) @ mats[i]


def _rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of rotation vectors (N, 3), rad: I + a [r]x + b [r]x^2."""
    theta2 = np.einsum("ni,ni->n", rotvec, rotvec)
    theta = np.sqrt(theta2)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / safe)  # sin(t) / t
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / safe**2)
    x, y, z = rotvec[:, 0], rotvec[:, 1], rotvec[:, 2]
    m = np.empty((rotvec.shape[0], 3, 3))
    m[:, 0, 0] = 1.0 - b * (y * y + z * z)
    m[:, 1, 1] = 1.0 - b * (x * x + z * z)
    m[:, 2, 2] = 1.0 - b * (x * x + y * y)
    m[:, 0, 1] = b * x * y - a * z
    m[:, 1, 0] = b * x * y + a * z
    m[:, 0, 2] = b * x * z + a * y
    m[:, 2, 0] = b * x * z - a * y
    m[:, 1, 2] = b * y * z - a * x
    m[:, 2, 1] = b * y * z + a * x
    return m


@dataclass(frozen=True, eq=False)
class PositionCache:
    """Positions (and velocities) at record times, interpolated as the cache type says.

    Parameters
    ----------
    et : array_like, shape (N,)
        Record times, s past J2000 TDB.
    position_km : array_like, shape (N, 3)
        Positions, km (for the cubes: relative to the Moon's centre, J2000).
    velocity_km_s : array_like, shape (N, 3), optional
        Velocities, km/s (needed by ``"hermite"``).
    kind : {"linear", "hermite", "lagrange", "polynomial"}
        ISIS's ``CacheType``: ``Linear``, ``HermiteSpline``, ALE's Lagrange, ``PolyFunction``.
    coefficients : array_like, shape (D + 1, 3), optional
        ``"polynomial"``: ``p(et) = sum_k c_k ((et - base_time) / time_scale)^k``.
    base_time, time_scale : float
        Of the polynomial, s.
    """

    et: np.ndarray
    position_km: np.ndarray
    velocity_km_s: np.ndarray | None = None
    kind: str = "linear"
    coefficients: np.ndarray | None = None
    base_time: float = 0.0
    time_scale: float = 1.0

    def __post_init__(self):
        et = np.asarray(self.et, dtype=float).reshape(-1)
        pos = np.asarray(self.position_km, dtype=float).reshape(et.size, 3)
        if self.kind not in _KINDS:
            raise ValueError(f"kind must be one of {_KINDS}, got {self.kind!r}")
        if et.size > 1 and not np.all(np.diff(et) > 0):
            raise ValueError("record times must increase")
        vel = None
        if self.velocity_km_s is not None:
            vel = np.asarray(self.velocity_km_s, dtype=float).reshape(et.size, 3)
        if self.kind == "hermite" and (vel is None or et.size < 2):
            raise ValueError("a Hermite cache needs velocities and at least 2 records")
        coef = None
        if self.kind == "polynomial":
            if self.coefficients is None:
                raise ValueError("a polynomial cache needs coefficients")
            coef = np.asarray(self.coefficients, dtype=float).reshape(-1, 3)
            if not self.time_scale > 0:
                raise ValueError("time_scale must be positive")
        object.__setattr__(self, "et", et)
        object.__setattr__(self, "position_km", pos)
        object.__setattr__(self, "velocity_km_s", vel)
        object.__setattr__(self, "coefficients", coef)

    @property
    def span(self) -> tuple[float, float]:
        """First and last record time, s."""
        return float(self.et[0]), float(self.et[-1])

    def at(self, et, *, epoch: float = 0.0) -> np.ndarray:
        """Positions at the times ``epoch + et`` (M,), km, shape (M, 3).

        Times near J2000 + 3e8 s resolve only 6e-8 s in float64; passing them as offsets
        from an ``epoch`` keeps the interpolation exact to the offsets' precision.
        """
        t = _times(et)
        if self.kind == "polynomial":
            x = (t + (epoch - self.base_time)) / self.time_scale
            powers = x[:, None] ** np.arange(self.coefficients.shape[0])[None, :]
            return powers @ self.coefficients
        if self.et.size == 1:
            return np.broadcast_to(self.position_km[0], (t.size, 3)).copy()
        tr = self.et - epoch
        if self.kind == "hermite":
            return hermite_interpolate(tr, self.position_km, self.velocity_km_s, t)[0]
        if self.kind == "lagrange":
            return lagrange_interpolate(tr, self.position_km, t)
        i = _interval(tr, t)
        w = ((t - tr[i]) / (tr[i + 1] - tr[i]))[:, None]
        return (1 - w) * self.position_km[i] + w * self.position_km[i + 1]


@dataclass(frozen=True, eq=False)
class RotationCache:
    """Rotations J2000 -> a frame at record times: ``M(et) = constant @ slerp(q)(et)``.

    Parameters
    ----------
    et : array_like, shape (N,)
        Record times, s past J2000 TDB.
    quaternions : array_like, shape (N, 4)
        SPICE quaternions (scalar first) J2000 -> the time-dependent frame.
    constant : array_like, shape (3, 3), optional
        The table's ``ConstantRotation`` (time-dependent frame -> target frame).
    """

    et: np.ndarray
    quaternions: np.ndarray
    constant: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        et = np.asarray(self.et, dtype=float).reshape(-1)
        q = np.asarray(self.quaternions, dtype=float).reshape(et.size, 4)
        if et.size > 1 and not np.all(np.diff(et) > 0):
            raise ValueError("record times must increase")
        c = np.asarray(self.constant, dtype=float).reshape(3, 3)
        object.__setattr__(self, "et", et)
        object.__setattr__(self, "quaternions", q)
        object.__setattr__(self, "constant", c)

    @property
    def span(self) -> tuple[float, float]:
        """First and last record time, s."""
        return float(self.et[0]), float(self.et[-1])

    @cached_property
    def _tables(self) -> tuple[np.ndarray, np.ndarray]:
        return _slerp_tables(self.quaternions)

    def at(self, et, *, epoch: float = 0.0) -> np.ndarray:
        """Matrices frame-from-J2000 at the times ``epoch + et`` (M,), shape (M, 3, 3)."""
        return self.constant @ _slerp(self.et - epoch, *self._tables, _times(et))


@dataclass(frozen=True)
class LineScanDetector:
    """Detector line and optics, from an instrument's NAIF keywords (ISIS's focal-plane map).

    A detector pixel ``(sample, line)`` (ISIS 1-based detector coordinates) lies in the focal
    plane at ``x = TRANSX . (1, cs, cl)``, ``y = TRANSY . (1, cs, cl)`` mm with
    ``cs = sample - boresight_sample``, ``cl = line - boresight_line``; the line of a
    line-scan detector is ``detector_line`` (ISIS's detector line offset). Its look vector is
    ``(x_u, y_u, z_direction * focal_length)`` in the instrument frame after the distortion
    is removed.

    Parameters
    ----------
    focal_length_mm : float
    transx, transy : tuple of 3 float
        mm; the affine map detector -> focal plane.
    boresight_sample, boresight_line : float
        Detector origin, px (ISIS ``BORESIGHT_SAMPLE``/``LINE``).
    detector_line : float, optional
        Detector line of the sensor row, px.
    sample_summing : float, optional
        Detector samples per image sample.
    starting_sample : float, optional
        First detector sample read out (ISIS ``SampleFirstPixel + 1``).
    z_direction : float, optional
        +1 or -1: the sign of the boresight in the instrument frame.
    distortion : {"none", "lro_nac", "lro_wac"}
        ``"lro_nac"``: the one-term distortion along the detector of ISIS's
        ``LroNarrowAngleDistortionMap``, ``y_u = y / (1 + k y^2)``, ``x_u = x``;
        ``"lro_wac"``: the radial one of ``LroWideAngleCameraDistortionMap``,
        ``(x_u, y_u) = (x, y) (1 + k1 r^2 + k2 r^4 + k3 r^6)``.
    od_k : tuple of float, optional
        Distortion coefficients (``"lro_nac"``: k, 1/mm^2; ``"lro_wac"``: k1, k2, k3).
    """

    focal_length_mm: float
    transx: tuple[float, float, float]
    transy: tuple[float, float, float]
    boresight_sample: float
    boresight_line: float = 0.0
    detector_line: float = 0.0
    sample_summing: float = 1.0
    starting_sample: float = 1.0
    z_direction: float = 1.0
    distortion: str = "none"
    od_k: tuple[float, ...] = ()

    def __post_init__(self):
        if not self.focal_length_mm > 0:
            raise ValueError("focal_length_mm must be positive")
        if self.z_direction not in (1.0, -1.0):
            raise ValueError("z_direction must be +1 or -1")
        if self.distortion not in ("none", "lro_nac", "lro_wac"):
            raise ValueError(f"unknown distortion {self.distortion!r}")
        a = np.array([[self.transx[1], self.transx[2]], [self.transy[1], self.transy[2]]])
        if abs(np.linalg.det(a)) == 0:
            raise ValueError("TRANSX/TRANSY are singular")
        if not self.sample_summing > 0:
            raise ValueError("sample_summing must be positive")

    @property
    def _affine(self) -> tuple[np.ndarray, np.ndarray]:
        a = np.array([[self.transx[1], self.transx[2]], [self.transy[1], self.transy[2]]])
        return a, np.array([self.transx[0], self.transy[0]])

    def focal_plane(self, detector_sample, detector_line=None) -> np.ndarray:
        """Distorted focal-plane ``(x, y)`` mm of detector pixels, shape (N, 2).

        ``detector_line`` defaults to the sensor row :attr:`detector_line` (line scan);
        a push-frame camera passes each pixel's.
        """
        s = np.asarray(detector_sample, dtype=float).reshape(-1)
        line = self.detector_line if detector_line is None else detector_line
        line = np.broadcast_to(np.asarray(line, dtype=float).reshape(-1), s.shape)
        a, b = self._affine
        cs = s - self.boresight_sample
        cl = line - self.boresight_line
        return np.stack([cs, cl], axis=-1) @ a.T + b

    def detector_coordinates(self, xy_mm) -> np.ndarray:
        """Inverse of :meth:`focal_plane`: ``(sample, line)`` detector px, shape (N, 2)."""
        a, b = self._affine
        c = (np.asarray(xy_mm, dtype=float).reshape(-1, 2) - b) @ np.linalg.inv(a).T
        return c + np.array([self.boresight_sample, self.boresight_line])

    def undistort(self, xy_mm) -> np.ndarray:
        """Distorted -> undistorted focal-plane mm, shape (N, 2)."""
        xy = np.array(xy_mm, dtype=float).reshape(-1, 2)
        if self.distortion == "lro_nac" and self.od_k:
            y = xy[:, 1]
            xy[:, 1] = y / (1.0 + self.od_k[0] * y * y)
        elif self.distortion == "lro_wac":
            xy *= self._wac_factor(np.sum(xy * xy, axis=1))[:, None]
        return xy

    def _wac_factor(self, rr):
        k = tuple(self.od_k) + (0.0,) * (3 - len(self.od_k))
        return 1.0 + k[0] * rr + k[1] * rr * rr + k[2] * rr * rr * rr

    def distort(self, xy_u_mm) -> np.ndarray:
        """Undistorted -> distorted focal-plane mm (Newton's method to 1e-14 mm), (N, 2)."""
        xy = np.array(xy_u_mm, dtype=float).reshape(-1, 2)
        if self.distortion == "lro_nac" and self.od_k:
            k, yu = self.od_k[0], xy[:, 1].copy()
            y = yu.copy()
            for _ in range(30):
                den = 1.0 + k * y * y
                h = y / den - yu
                dh = (1.0 - k * y * y) / (den * den)
                step = h / dh
                y = y - step
                if np.all(np.abs(step) < 1e-14):
                    break
            xy[:, 1] = y
        elif self.distortion == "lro_wac":
            # radius: r_u = r f(r^2) with f the factor; Newton on r from r_u
            ru = np.hypot(xy[:, 0], xy[:, 1])
            k = tuple(self.od_k) + (0.0,) * (3 - len(self.od_k))
            r = ru.copy()
            for _ in range(30):
                rr = r * r
                h = r * self._wac_factor(rr) - ru
                dh = 1.0 + 3 * k[0] * rr + 5 * k[1] * rr * rr + 7 * k[2] * rr * rr * rr
                step = h / dh
                r = r - step
                if np.all(np.abs(step) < 1e-14):
                    break
            with np.errstate(invalid="ignore", divide="ignore"):
                scale = np.where(ru > 0, r / ru, 1.0 / self._wac_factor(0.0 * ru))
            xy *= scale[:, None]
        return xy

    def look(self, detector_sample, detector_line=None) -> np.ndarray:
        """Unit look vectors in the instrument frame of detector pixels, shape (N, 3)."""
        xy = self.undistort(self.focal_plane(detector_sample, detector_line))
        d = np.column_stack([xy, np.full(xy.shape[0], self.z_direction * self.focal_length_mm)])
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def from_look(self, d_inst) -> tuple[np.ndarray, np.ndarray]:
        """Detector ``(sample, line)`` where instrument-frame directions meet the focal plane.

        Returns
        -------
        sl : ndarray, shape (N, 2)
            Detector px; NaN for directions behind the focal plane.
        in_front : ndarray of bool, shape (N,)
        """
        d = np.asarray(d_inst, dtype=float).reshape(-1, 3)
        zf = d[:, 2] * self.z_direction
        in_front = zf > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            xy_u = self.focal_length_mm * d[:, :2] / zf[:, None]
        xy_u[~in_front] = np.nan
        return self.detector_coordinates(self.distort(xy_u)), in_front

    def to_dict(self) -> dict:
        """The detector's parameters (JSON-ready)."""
        return {"focal_length_mm": self.focal_length_mm, "transx": list(self.transx),
                "transy": list(self.transy), "boresight_sample": self.boresight_sample,
                "boresight_line": self.boresight_line, "detector_line": self.detector_line,
                "sample_summing": self.sample_summing,
                "starting_sample": self.starting_sample, "z_direction": self.z_direction,
                "distortion": self.distortion, "od_k": list(self.od_k)}


def photometric_angles(points_km, observer_km, sun_km, *, normals=None):
    """Incidence, emission and phase angles at surface points, degrees.

    Parameters
    ----------
    points_km : array_like, shape (N, 3)
        Surface points (MOON_ME, km).
    observer_km, sun_km : array_like, shape (N, 3) or (3,)
        Positions of the camera and of the Sun in the same frame, km.
    normals : array_like, shape (N, 3), optional
        Surface normals; default the sphere's (``P / |P|``), as ISIS without a DEM.

    Returns
    -------
    incidence, emission, phase : ndarray, shape (N,)
        Angles between the normal and the Sun, the normal and the camera, the Sun and the
        camera (seen from the point), degrees.
    """
    p = np.asarray(points_km, dtype=float).reshape(-1, 3)
    n = p if normals is None else np.asarray(normals, dtype=float).reshape(-1, 3)

    def unit(a):
        a = np.broadcast_to(np.asarray(a, dtype=float), p.shape)
        return a / np.linalg.norm(a, axis=1, keepdims=True)

    n, s, o = unit(n), unit(np.asarray(sun_km, dtype=float) - p), unit(
        np.asarray(observer_km, dtype=float) - p)

    def angle(a, b):
        return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))

    return angle(n, s), angle(n, o), angle(s, o)


@dataclass(frozen=True, eq=False)
class LineScanCamera:
    """A line-scan image: detector, per-line times, trajectory and attitude.

    Parameters
    ----------
    width, height : int
        Size of the image (the cube), px.
    detector : LineScanDetector
    et_start : float
        Time of the top edge of the full image's first line, s past J2000 TDB.
    line_rate_s : float
        Seconds per image line.
    position : PositionCache
        Camera relative to the Moon's centre, J2000, km.
    pointing : RotationCache
        J2000 -> instrument frame.
    body : RotationCache
        J2000 -> MOON_ME.
    sun : PositionCache, optional
        Sun relative to the Moon's centre, J2000, km.
    alpha : tuple of 4 float, optional
        ``(u0, su, v0, sv)``: ``u_full = u0 + su u``, ``v_full = v0 + sv v`` (the AlphaCube of
        a crop or reduction; identity by default).
    name : str, optional
        The instrument, for messages.
    position_correction_km : array_like, shape (K + 1, 3), optional
        Polynomial added to the camera centre (MOON_ME, km): ``sum_k c_k tau^k`` with
        ``tau = (dt - correction_mid_s) / correction_half_s`` (-1..1 over the image).
    attitude_correction_rad : array_like, shape (K + 1, 3), optional
        Polynomial rotation vector (instrument axes, rad) applied after the pointing:
        ``inst_from_me = Rod(sum_k a_k tau^k) @ inst_from_me``.
    correction_mid_s, correction_half_s : float, optional
        The polynomials' time origin and scale after ``et_start``, s (default the image's
        middle line and half its duration).
    """

    width: int
    height: int
    detector: LineScanDetector
    et_start: float
    line_rate_s: float
    position: PositionCache
    pointing: RotationCache
    body: RotationCache
    sun: PositionCache | None = None
    alpha: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)
    name: str = "line scan"
    position_correction_km: np.ndarray | None = None
    attitude_correction_rad: np.ndarray | None = None
    correction_mid_s: float | None = None
    correction_half_s: float | None = None

    def __post_init__(self):
        if int(self.width) != self.width or int(self.height) != self.height or \
                self.width <= 0 or self.height <= 0:
            raise ValueError("width and height must be positive integers")
        if not self.line_rate_s > 0:
            raise ValueError("line_rate_s must be positive")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for name in ("position_correction_km", "attitude_correction_rad"):
            value = getattr(self, name)
            if value is not None:
                arr = np.array(value, dtype=float).reshape(-1, 3)
                arr.setflags(write=False)
                object.__setattr__(self, name, arr)
        if self.correction_mid_s is None:
            object.__setattr__(self, "correction_mid_s",
                               float(self.dt_of_line([0.5 * self.height])[0]))
        if self.correction_half_s is None:
            half = 0.5 * abs(float(np.diff(self.dt_of_line([0.0, self.height]))[0]))
            object.__setattr__(self, "correction_half_s", half if half > 0 else 1.0)

    def with_corrections(self, position_km=None, attitude_rad=None) -> LineScanCamera:
        """This camera with the polynomial corrections replaced (see the class parameters)."""
        from dataclasses import replace

        return replace(self, position_correction_km=position_km,
                       attitude_correction_rad=attitude_rad)

    def correction_time(self, dt) -> np.ndarray:
        """``tau`` of times ``dt`` after ``et_start``: -1..1 over the image, shape (N,)."""
        return (_times(dt) - self.correction_mid_s) / self.correction_half_s

    # -- time ----------------------------------------------------------------------------
    def et_of_line(self, v) -> np.ndarray:
        """Exposure time of image lines ``v`` (continuous, cube px), s, shape (N,)."""
        return self.et_start + self.dt_of_line(v)

    def dt_of_line(self, v) -> np.ndarray:
        """Exposure time of lines ``v`` after :attr:`et_start`, s, shape (N,) (full precision)."""
        v = np.asarray(v, dtype=float).reshape(-1)
        return self.line_rate_s * (self.alpha[2] + self.alpha[3] * v)

    def line_of_et(self, et) -> np.ndarray:
        """Inverse of :meth:`et_of_line`, cube px, shape (N,)."""
        et = np.asarray(et, dtype=float).reshape(-1)
        return ((et - self.et_start) / self.line_rate_s - self.alpha[2]) / self.alpha[3]

    def _detector_sample(self, u) -> np.ndarray:
        u_full = self.alpha[0] + self.alpha[1] * np.asarray(u, dtype=float).reshape(-1)
        return u_full * self.detector.sample_summing + (self.detector.starting_sample - 1) + 0.5

    def _u_of_detector_sample(self, ds) -> np.ndarray:
        u_full = (ds - 0.5 - (self.detector.starting_sample - 1)) / self.detector.sample_summing
        return (u_full - self.alpha[0]) / self.alpha[1]

    # -- trajectory ----------------------------------------------------------------------
    def state(self, dt) -> tuple[np.ndarray, np.ndarray]:
        """Camera centre (N, 3) km and ``inst_from_me`` (N, 3, 3), MOON_ME.

        Parameters
        ----------
        dt : array_like, shape (N,)
            Times after :attr:`et_start`, s.
        """
        dt = _times(dt)
        e = self.et_start
        me = self.body.at(dt, epoch=e)
        c = np.einsum("nij,nj->ni", me, self.position.at(dt, epoch=e))
        inst = self.pointing.at(dt, epoch=e) @ np.transpose(me, (0, 2, 1))
        if self.position_correction_km is not None or self.attitude_correction_rad is not None:
            tau = self.correction_time(dt)
            if self.position_correction_km is not None:
                k = self.position_correction_km.shape[0]
                c = c + (tau[:, None] ** np.arange(k)) @ self.position_correction_km
            if self.attitude_correction_rad is not None:
                k = self.attitude_correction_rad.shape[0]
                rot = _rodrigues((tau[:, None] ** np.arange(k)) @ self.attitude_correction_rad)
                inst = rot @ inst
        return c, inst

    def sun_me(self, dt) -> np.ndarray:
        """Sun relative to the Moon's centre at ``et_start + dt``, MOON_ME km, (N, 3)."""
        if self.sun is None:
            raise ValueError("this camera has no Sun position")
        dt = _times(dt)
        e = self.et_start
        return np.einsum("nij,nj->ni", self.body.at(dt, epoch=e), self.sun.at(dt, epoch=e))

    def pose_at_line(self, v: float) -> Pose:
        """The instantaneous frame pose of line ``v`` (:attr:`cam_from_instrument`)."""
        c, inst = self.state(self.dt_of_line([v]))
        return Pose.from_center(self.cam_from_instrument @ inst[0], c[0])

    @property
    def cam_from_instrument(self) -> np.ndarray:
        """(3, 3): the project's camera frame of a line from the instrument frame.

        Camera +x along increasing detector samples in the focal plane, +z the boresight
        (``z_direction``), +y = z x x, so the frame is a proper rotation of the instrument's;
        whether +y points along increasing image lines depends on the flight direction.
        """
        d = self.detector
        x = np.array([d.transx[1], d.transy[1], 0.0])
        x /= np.linalg.norm(x)
        z = np.array([0.0, 0.0, d.z_direction])
        return np.array([x, np.cross(z, x), z])

    # -- image -> ground -----------------------------------------------------------------
    def rays_world(self, uv) -> tuple[np.ndarray, np.ndarray]:
        """Pixels -> rays in MOON_ME.

        Parameters
        ----------
        uv : array_like, shape (N, 2)
            Pixels (cube px).

        Returns
        -------
        origins : ndarray, shape (N, 3)
            The camera centre at each pixel's line, km.
        dirs : ndarray, shape (N, 3)
            Unit directions.
        """
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        look = self.detector.look(self._detector_sample(uv[:, 0]))
        c, inst = self.state(self.dt_of_line(uv[:, 1]))
        return c, np.einsum("nji,nj->ni", inst, look)

    def image_to_ground(self, uv, *, dem=None, radius_km: float = R_MOON_KM) -> np.ndarray:
        """Surface points seen at pixels: the sphere, or the DEM (see ``intersect_dem``).

        Returns
        -------
        ndarray, shape (N, 3)
            MOON_ME km; NaN where the ray misses.
        """
        o, d = self.rays_world(uv)
        if dem is None:
            return intersect_sphere(o, d, radius_km=radius_km)
        return intersect_dem(o, d, dem, radius_km=radius_km)

    def photometric_angles(self, uv, *, dem=None, radius_km: float = R_MOON_KM):
        """Incidence, emission, phase (deg, each (N,)) at pixels, on the sphere or the DEM.

        The normal is the sphere's (ISIS's ellipsoid angles of a spherical Moon); the camera
        and the Sun are taken at each pixel's line time.
        """
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        p = self.image_to_ground(uv, dem=dem, radius_km=radius_km)
        dt = self.dt_of_line(uv[:, 1])
        c, _ = self.state(dt)
        return photometric_angles(p, c, self.sun_me(dt))

    # -- ground -> image -----------------------------------------------------------------
    def _line_residual(self, v, X) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Detector line offset of points X seen at lines v, their detector sample, in front."""
        c, inst = self.state(self.dt_of_line(v))
        d = np.einsum("nij,nj->ni", inst, X - c)
        sl, front = self.detector.from_look(d)
        return sl[:, 1] - self.detector.detector_line, sl[:, 0], front

    def search_lines(self) -> tuple[float, float]:
        """Lines (cube px) the ground -> image search covers.

        The image extended by its own height each way, within the time the position and
        pointing records cover extended by a quarter of that span (the caches' end
        intervals are continued there, as ISIS does); the image itself always.
        """
        lo, hi = -float(self.height), 2.0 * float(self.height)
        if self.position.et.size > 1 and self.pointing.et.size > 1:
            t0 = max(self.position.span[0], self.pointing.span[0])
            t1 = min(self.position.span[1], self.pointing.span[1])
            pad = 0.25 * (t1 - t0)
            a, b = sorted(self.line_of_et([t0 - pad, t1 + pad]))
            lo, hi = max(lo, a), min(hi, b)
        return min(lo, 0.0), max(hi, float(self.height))

    def ground_to_image(self, X_world, *, tol_px: float = 1e-9, n_grid: int = 33,
                        max_iter: int = 100,
                        lines_hint=None) -> tuple[np.ndarray, np.ndarray]:
        """Pixels of MOON_ME points: the line where each point crosses the detector line.

        The detector-line offset ``g(v)`` of a point's image is nearly linear in the line
        ``v``: secant steps from the image's first and last quarter lines converge in a few
        evaluations. A point they leave unconverged, or outside :meth:`search_lines`, is
        bracketed on ``n_grid`` lines over :meth:`search_lines` (first sign change) and
        refined by the Illinois method; a point with no sign change (never under the
        detector, behind the camera) gives NaN.

        Parameters
        ----------
        X_world : array_like, shape (N, 3)
            MOON_ME km.
        tol_px : float, optional
            Line tolerance, px.
        n_grid : int, optional
            Lines sampled to bracket the root where the secant steps fail.
        max_iter : int, optional
        lines_hint : array_like, shape (N,), optional
            Lines near the answers (e.g. of a nearby camera): the secant steps start one line
            either side of them instead of at the quarter lines.

        Returns
        -------
        uv : ndarray, shape (N, 2)
            Cube pixels; NaN where not seen.
        ok : ndarray of bool, shape (N,)
            Converged, in front of the camera.
        """
        X = np.asarray(X_world, dtype=float).reshape(-1, 3)
        n = X.shape[0]
        uv = np.full((n, 2), np.nan)
        ok = np.zeros(n, dtype=bool)
        if n == 0:
            return uv, ok
        lo, hi = self.search_lines()
        v, conv = self._secant_lines(X, lo, hi, tol_px=tol_px, hint=lines_hint)
        rest = np.nonzero(~conv)[0]
        if rest.size:
            v[rest], conv[rest] = self._bracketed_lines(X[rest], lo, hi, tol_px=tol_px,
                                                        n_grid=n_grid, max_iter=max_iter)
        idx = np.nonzero(conv)[0]
        _, ds, front = self._line_residual(v[idx], X[idx])
        good = front & np.isfinite(ds)
        uv[idx[good], 0] = self._u_of_detector_sample(ds[good])
        uv[idx[good], 1] = v[idx[good]]
        ok[idx[good]] = True
        return uv, ok

    def _secant_lines(self, X, lo, hi, *, tol_px, max_iter: int = 12, hint=None):
        """Secant iteration on g(v) from two lines; (lines (N,), converged (N,))."""
        n = X.shape[0]
        v = np.full(n, np.nan)
        conv = np.zeros(n, dtype=bool)
        act = np.arange(n)
        v0 = np.full(n, lo + 0.25 * (hi - lo))
        v1 = np.full(n, lo + 0.75 * (hi - lo))
        if hint is not None:
            h = np.asarray(hint, dtype=float).reshape(-1)
            good = np.isfinite(h)
            v0[good] = np.clip(h[good] - 1.0, lo, hi)
            v1[good] = np.clip(h[good] + 1.0, lo, hi)
            same = v0 == v1
            v1[same] = np.where(v0[same] > lo, v0[same] - 1.0, v0[same] + 1.0)
        g0 = self._line_residual(v0, X)[0]
        g1 = self._line_residual(v1, X)[0]
        for _ in range(max_iter):
            with np.errstate(divide="ignore", invalid="ignore"):
                v2 = v1 - g1 * (v1 - v0) / (g1 - g0)
            bad = ~np.isfinite(v2) | (v2 < lo) | (v2 > hi)
            done = ~bad & (np.abs(v2 - v1) <= tol_px)
            v[act[done]] = v2[done]
            conv[act[done]] = True
            keep = ~bad & ~done
            if not np.any(keep):
                break
            act, v0, g0, v1 = act[keep], v1[keep], g1[keep], v2[keep]
            g1 = self._line_residual(v1, X[act])[0]
        return v, conv

    def _bracketed_lines(self, X, lo, hi, *, tol_px, n_grid, max_iter):
        """First sign change of g on a grid of lines, refined by Illinois; (lines, ok)."""
        n = X.shape[0]
        grid = np.linspace(lo, hi, max(int(n_grid), 2))
        a = np.full(n, np.nan)
        b = np.full(n, np.nan)
        ga = np.full(n, np.nan)
        gb = np.full(n, np.nan)
        found = np.zeros(n, dtype=bool)
        g_prev = None
        for k, vk in enumerate(grid):
            g, _, front = self._line_residual(np.full(n, vk), X)
            g = np.where(front, g, np.nan)
            if g_prev is not None:
                new = ~found & np.isfinite(g) & np.isfinite(g_prev) & \
                    (np.sign(g) != np.sign(g_prev))
                a[new], b[new], ga[new], gb[new] = grid[k - 1], vk, g_prev[new], g[new]
                found |= new
            g_prev = g
        v = np.full(n, np.nan)
        idx = np.nonzero(found)[0]
        a, b, ga, gb, Xi = a[idx], b[idx], ga[idx], gb[idx], X[idx]
        side = np.zeros(idx.size, dtype=int)
        for _ in range(max_iter):
            conv = (np.abs(b - a) <= tol_px) | (ga == 0) | (gb == 0)
            if np.all(conv):
                break
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (a * gb - b * ga) / (gb - ga)
            s = np.where(np.isfinite(s) & (s > np.minimum(a, b)) & (s < np.maximum(a, b)),
                         s, 0.5 * (a + b))
            gs = self._line_residual(s, Xi)[0]
            gs = np.where(np.isfinite(gs), gs, 0.0)
            keep_b = np.sign(gs) == np.sign(ga)  # the root lies in [s, b]
            # Illinois: halve the kept end's value when the same end is kept twice
            a_new = np.where(keep_b, s, a)
            ga_new = np.where(keep_b, gs, np.where(side == -1, ga * 0.5, ga))
            b_new = np.where(keep_b, b, s)
            gb_new = np.where(keep_b, np.where(side == 1, gb * 0.5, gb), gs)
            side = np.where(keep_b, 1, -1)
            a, ga = np.where(conv, a, a_new), np.where(conv, ga, ga_new)
            b, gb = np.where(conv, b, b_new), np.where(conv, gb, gb_new)
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.where(ga == 0, a, np.where(gb == 0, b, (a * gb - b * ga) / (gb - ga)))
        root = np.where(np.isfinite(root), root, 0.5 * (a + b))
        done = (np.abs(b - a) <= tol_px) | (ga == 0) | (gb == 0)
        v[idx] = root
        ok = np.zeros(n, dtype=bool)
        ok[idx] = done
        return v, ok

    def project_world(self, X_world) -> tuple[np.ndarray, np.ndarray]:
        """``project_world`` of the frame cameras without a pose: ``uv`` (N, 2), ``ok`` (N,)."""
        return self.ground_to_image(X_world)

    def local_frame_camera(self, *, v: float | None = None, n: int = 21,
                           radius_km: float = R_MOON_KM):
        """The frame camera that best stands in for this image on the sphere.

        The pose is :meth:`pose_at_line` of line ``v`` (default the middle line), turned
        about its boresight by 180 deg when the flight runs towards its -y; ``fx, fy, cx, cy``
        are fitted by least squares so that the sphere points of an ``n`` x ``n`` grid of
        pixels project back to those pixels. When the detector's sample direction and the
        flight direction make a left-handed pair with the boresight, the image is the
        mirror image of any frame camera's: the stand-in then describes the image with its
        samples reversed (``u' = width - u``) and ``mirrored`` is True. For a short strip (the
        NAC crop: 400 lines, 0.15 s) the residual is small and the frame-camera stages can
        run on the stand-in; its size says how far it can be trusted (heights shift points
        by a parallax the stand-in does not model).

        Returns
        -------
        camera : FrameCamera
        pose : Pose
        mirrored : bool
        residual_px : ndarray, shape (n * n,)
            Distance between each grid pixel (in the stand-in's image) and its projection.
        """
        from pipeline.geometry.camera import FrameCamera

        v = 0.5 * self.height if v is None else float(v)
        pose = self.pose_at_line(v)
        u_g, v_g = np.meshgrid(np.linspace(0, self.width, n), np.linspace(0, self.height, n))
        uv = np.c_[u_g.ravel(), v_g.ravel()]
        X = self.image_to_ground(uv, radius_km=radius_km)
        good = np.all(np.isfinite(X), axis=1)
        if good.sum() < 4:
            raise ValueError("fewer than 4 pixels of the image meet the sphere")

        def fit(p, target_u):
            xc = p.transform(X[good])
            x, y = xc[:, 0] / xc[:, 2], xc[:, 1] / xc[:, 2]
            fx, cx = np.linalg.lstsq(np.c_[x, np.ones_like(x)], target_u, rcond=None)[0]
            fy, cy = np.linalg.lstsq(np.c_[y, np.ones_like(y)], uv[good, 1], rcond=None)[0]
            return fx, fy, cx, cy

        fx, fy, cx, cy = fit(pose, uv[good, 0])
        if fy < 0:
            pose = Pose.from_center(np.diag([-1.0, -1.0, 1.0]) @ pose.R, pose.center_km)
            fx, fy, cx, cy = fit(pose, uv[good, 0])
        mirrored = bool(fx < 0)
        target = uv.copy()
        if mirrored:
            target[:, 0] = self.width - uv[:, 0]
            fx, fy, cx, cy = fit(pose, target[good, 0])
        cam = FrameCamera(self.width, self.height, float(fx), float(fy), float(cx), float(cy))
        residual = np.full(uv.shape[0], np.nan)
        residual[good] = np.linalg.norm(cam.project(pose.transform(X[good])) - target[good],
                                        axis=1)
        return cam, pose, mirrored, residual

    def to_dict(self) -> dict:
        """A summary of the model (its tables stay in the cube)."""
        return {"model": "linescan", "name": self.name, "width": self.width,
                "height": self.height, "et_start_tdb_s": self.et_start,
                "line_rate_s": self.line_rate_s, "alpha": list(self.alpha),
                "detector": self.detector.to_dict(), "position_cache": self.position.kind}


@dataclass(frozen=True)
class PushFrameBand:
    """One band (filter) of a push-frame camera: its own rows of the detector and optics.

    Parameters
    ----------
    detector : LineScanDetector
        The band's focal length, TRANSX/TRANSY, boresight (ISIS detector origin, 1-based)
        and distortion; ``detector_line`` is unused (each pixel has its own row).
    first_line : float
        0-based detector row of the band's first framelet line (ISIS ``FILTER_OFFSET``).
    framelet_offset : int
        Framelets the band is padded by at the top of the cube (ISIS ``ColorOffset`` order).
    name : str
        The filter, e.g. ``"415 nm"``.
    """

    detector: LineScanDetector
    first_line: float
    framelet_offset: int = 0
    name: str = ""


@dataclass(frozen=True, eq=False)
class PushFrameCamera:
    """A push-frame image (the LRO WAC): framelets of a few lines, each a frame exposure.

    Cube line ``v`` (continuous) belongs to framelet ``k = floor(v / h) + 1`` (``h`` the
    framelet height in cube lines), exposed at ``et_start + (k - 1 - offset) * rate``;
    within it the pixel is detector row ``first_line + (v - h (k - 1)) * line_summing + 0.5``
    (ISIS 1-based, ``PushFrameCameraDetectorMap`` with framelets not flipped) and detector
    sample ``(u_full) summing + starting_sample + 0.5``. Every framelet is a frame camera at its
    time (:meth:`framelet_pose`); the bands see the ground through different detector rows.

    Parameters
    ----------
    width, height : int
        Size of the cube, px.
    bands : tuple of PushFrameBand
    et_start : float
        Time of the first framelet's exposure centre, s past J2000 TDB.
    framelet_rate_s : float
        Seconds between framelets.
    framelet_height : int
        Detector lines per framelet (unsummed).
    sample_summing, line_summing : float
    starting_sample : float
        First detector sample read out (1-based).
    position, pointing, body, sun
        As :class:`LineScanCamera`.
    name : str
    """

    width: int
    height: int
    bands: tuple
    et_start: float
    framelet_rate_s: float
    framelet_height: int
    position: PositionCache
    pointing: RotationCache
    body: RotationCache
    sun: PositionCache | None = None
    sample_summing: float = 1.0
    line_summing: float = 1.0
    starting_sample: float = 1.0
    name: str = "push frame"

    def __post_init__(self):
        if not self.bands:
            raise ValueError("a push-frame camera needs at least one band")
        if not (self.framelet_rate_s > 0 and self.framelet_height > 0):
            raise ValueError("framelet_rate_s and framelet_height must be positive")

    @property
    def lines_per_framelet(self) -> int:
        """Cube lines per framelet (the framelet height over the line summing)."""
        return int(self.framelet_height / self.line_summing)

    def framelet_of_line(self, v) -> np.ndarray:
        """1-based framelet of cube lines ``v`` (continuous), shape (N,)."""
        v = np.asarray(v, dtype=float).reshape(-1)
        return np.floor(v / self.lines_per_framelet).astype(int) + 1

    def dt_of_framelet(self, k, *, band: int = 0) -> np.ndarray:
        """Exposure centre of framelets ``k`` (1-based) after :attr:`et_start`, s."""
        k = np.asarray(k, dtype=float).reshape(-1)
        return (k - 1 - self.bands[band].framelet_offset) * self.framelet_rate_s

    def _detector_pixels(self, uv, band: int):
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        k = self.framelet_of_line(uv[:, 1])
        h = self.lines_per_framelet
        framelet_v = uv[:, 1] - h * (k - 1)
        ds = uv[:, 0] * self.sample_summing + (self.starting_sample - 1) + 0.5
        dl = self.bands[band].first_line + framelet_v * self.line_summing + 0.5
        return k, ds, dl

    def state(self, dt) -> tuple[np.ndarray, np.ndarray]:
        """Camera centre (N, 3) and ``inst_from_me`` (N, 3, 3) at ``et_start + dt``, MOON_ME."""
        dt = _times(dt)
        e = self.et_start
        me = self.body.at(dt, epoch=e)
        c = np.einsum("nij,nj->ni", me, self.position.at(dt, epoch=e))
        return c, self.pointing.at(dt, epoch=e) @ np.transpose(me, (0, 2, 1))

    def sun_me(self, dt) -> np.ndarray:
        """Sun relative to the Moon's centre at ``et_start + dt``, MOON_ME km, (N, 3)."""
        if self.sun is None:
            raise ValueError("this camera has no Sun position")
        dt = _times(dt)
        e = self.et_start
        return np.einsum("nij,nj->ni", self.body.at(dt, epoch=e), self.sun.at(dt, epoch=e))

    def rays_world(self, uv, *, band: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) of a band -> ray origins (N, 3) km and unit directions, MOON_ME."""
        k, ds, dl = self._detector_pixels(uv, band)
        look = self.bands[band].detector.look(ds, dl)
        c, inst = self.state(self.dt_of_framelet(k, band=band))
        return c, np.einsum("nji,nj->ni", inst, look)

    def image_to_ground(self, uv, *, band: int = 0, dem=None,
                        radius_km: float = R_MOON_KM) -> np.ndarray:
        """Surface points (N, 3) of pixels of a band, sphere or DEM; NaN on a miss."""
        o, d = self.rays_world(uv, band=band)
        if dem is None:
            return intersect_sphere(o, d, radius_km=radius_km)
        return intersect_dem(o, d, dem, radius_km=radius_km)

    def photometric_angles(self, uv, *, band: int = 0, dem=None, normals=None,
                           radius_km: float = R_MOON_KM):
        """Incidence, emission, phase (deg) at pixels; the sphere's normals by default."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        p = self.image_to_ground(uv, band=band, dem=dem, radius_km=radius_km)
        k, _, _ = self._detector_pixels(uv, band)
        dt = self.dt_of_framelet(k, band=band)
        c, _ = self.state(dt)
        return photometric_angles(p, c, self.sun_me(dt), normals=normals)

    def framelet_pose(self, k: int, *, band: int = 0) -> Pose:
        """The frame pose of framelet ``k`` (camera +x along detector samples, +z boresight)."""
        c, inst = self.state(self.dt_of_framelet([k], band=band))
        d = self.bands[band].detector
        x = np.array([d.transx[1], d.transy[1], 0.0])
        x /= np.linalg.norm(x)
        z = np.array([0.0, 0.0, d.z_direction])
        return Pose.from_center(np.array([x, np.cross(z, x), z]) @ inst[0], c[0])

    def ground_to_image(self, X_world, *, band: int = 0,
                        parity: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Pixels of MOON_ME points in a band: each framelet is a frame exposure.

        Every framelet of the cube (only the odd or the even ones with ``parity``, as an
        ISIS odd/even framelet cube holds) projects the points; a point belongs to the
        framelet whose image of it falls inside the framelet's rows, the most central one
        where framelets overlap.

        Returns
        -------
        uv : ndarray, shape (N, 2)
            Cube pixels; NaN where no framelet sees the point.
        ok : ndarray of bool, shape (N,)
        """
        X = np.asarray(X_world, dtype=float).reshape(-1, 3)
        n = X.shape[0]
        h = self.lines_per_framelet
        det = self.bands[band].detector
        best = np.full(n, np.inf)
        uv = np.full((n, 2), np.nan)
        n_frames = int(np.ceil(self.height / h))
        for k in range(1, n_frames + 1):
            if parity == "odd" and k % 2 == 0 or parity == "even" and k % 2 == 1:
                continue
            c, inst = self.state(self.dt_of_framelet([k], band=band))
            d = (X - c[0]) @ inst[0].T
            sl, front = det.from_look(d)
            u = (sl[:, 0] - 0.5 - (self.starting_sample - 1)) / self.sample_summing
            fv = (sl[:, 1] - 0.5 - self.bands[band].first_line) / self.line_summing
            inside = front & (fv >= 0) & (fv < h) & (u >= 0) & (u <= self.width)
            v = fv + h * (k - 1)
            inside &= v < self.height
            off = np.abs(fv - 0.5 * h)
            take = inside & (off < best)
            best[take] = off[take]
            uv[take, 0] = u[take]
            uv[take, 1] = v[take]
        return uv, np.isfinite(best)
