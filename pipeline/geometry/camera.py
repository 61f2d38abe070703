"""Frame cameras, poses and the geometry of rays meeting the Moon.

Conventions (the project's CONVENTIONS, ``docs/cameras.md``):

* Pixel coordinates ``(u, v)`` = (sample, line), continuous, origin at the top-left corner of
  the top-left pixel, so the centre of pixel [row 0, col 0] is (0.5, 0.5) (COLMAP's habit;
  OpenCV puts that centre at (0, 0): :meth:`FrameCamera.to_opencv` shifts by half a pixel).
* Camera frame: +x right (increasing u), +y down (increasing v), +z forward (boresight).
* Pose: ``X_cam = R @ X_world + t`` (``cam_from_world``), kilometres; centre ``C = -R^T t``.
* World frame: MOON_ME, km; the Moon is the sphere of
  :data:`pipeline.geometry.selenography.R_MOON_KM`.

:class:`FrameCamera` is the OpenCV/COLMAP ``FULL_OPENCV`` model restricted to radial k1, k2, k3
and decentering p1, p2 (``OPENCV`` when k3 = 0). The Apollo Metric camera, whose distortion
is not of that family, lives in :mod:`pipeline.geometry.apollo_metric` with the same interface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol

import numpy as np

from pipeline.core.errors import InputError
from pipeline.geometry.selenography import R_MOON_KM, xyz_to_latlon

__all__ = [
    "Camera",
    "FrameCamera",
    "Pose",
    "camera_from_sidecar",
    "project_world",
    "rays_world",
    "intersect_sphere",
    "intersect_dem",
    "footprint",
    "ground_sample_distance_km",
    "sun_direction_in_image",
    "image_border_uv",
]


def _points(a, dim: int, name: str) -> np.ndarray:
    """Return ``a`` as float64 of shape (..., dim) or raise ValueError."""
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != dim:
        raise ValueError(f"{name} must have shape (..., {dim}), got {arr.shape}")
    return arr


class Camera(Protocol):
    """What every camera model offers (:class:`FrameCamera`, ``ApolloMetricCamera``)."""

    width: int
    height: int
    fx: float  # pinhole focal length, px (the linear part for interior-orientation models)
    fy: float
    cx: float
    cy: float

    def project(self, X_cam) -> np.ndarray: ...  # noqa: D102

    def unproject(self, uv) -> np.ndarray: ...  # noqa: D102

    def to_dict(self) -> dict: ...  # noqa: D102


# --------------------------------------------------------------------------------------------
# The OpenCV-family frame camera
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameCamera:
    """Pinhole camera with Brown-Conrady distortion in normalised coordinates (OpenCV's).

    With ideal normalised coordinates ``x = X/Z, y = Y/Z`` and ``r2 = x^2 + y^2``::

        x_d = x (1 + k1 r2 + k2 r2^2 + k3 r2^3) + 2 p1 x y + p2 (r2 + 2 x^2)
        y_d = y (1 + k1 r2 + k2 r2^2 + k3 r2^3) + p1 (r2 + 2 y^2) + 2 p2 x y
        u = fx x_d + cx,   v = fy y_d + cy

    exactly as ``cv2.projectPoints`` with ``distCoeffs = (k1, k2, p1, p2, k3)`` and COLMAP's
    ``FULL_OPENCV`` with k4 = k5 = k6 = 0, up to the half-pixel origin shift (see module doc).

    Parameters
    ----------
    width, height : int
        Image size, px.
    fx, fy : float
        Focal lengths, px.
    cx, cy : float
        Principal point, px, in this project's convention (pixel centre at +0.5).
    k1, k2, k3 : float
        Radial distortion coefficients (dimensionless, normalised coordinates).
    p1, p2 : float
        Decentering (tangential) coefficients.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def __post_init__(self):
        if int(self.width) != self.width or int(self.height) != self.height:
            raise ValueError("width and height must be integers")
        if self.width <= 0 or self.height <= 0:
            raise ValueError("width and height must be positive")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"fx and fy must be positive, got {self.fx}, {self.fy}")
        vals = (self.cx, self.cy, self.k1, self.k2, self.k3, self.p1, self.p2)
        if not np.all(np.isfinite(vals)):
            raise ValueError("camera parameters must be finite")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # -- intrinsics -----------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        """Calibration matrix (3, 3) in this project's pixel convention."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return any(c != 0.0 for c in (self.k1, self.k2, self.k3, self.p1, self.p2))

    def distort(self, xy_norm) -> np.ndarray:
        """Apply lens distortion to ideal normalised coordinates.

        Parameters
        ----------
        xy_norm : array_like, shape (..., 2)
            Ideal normalised coordinates ``(X/Z, Y/Z)``.

        Returns
        -------
        ndarray, shape (..., 2)
            Distorted normalised coordinates.
        """
        xy = _points(xy_norm, 2, "xy_norm")
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def _distort_jacobian(self, x, y):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        drad = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2)  # d radial / d r2
        a = radial + 2.0 * x * x * drad + 2.0 * self.p1 * y + 6.0 * self.p2 * x
        b = 2.0 * x * y * drad + 2.0 * self.p1 * x + 2.0 * self.p2 * y
        d = radial + 2.0 * y * y * drad + 6.0 * self.p1 * y + 2.0 * self.p2 * x
        return a, b, b, d

    def undistort(self, xy_dist, *, tol: float = 1e-14, max_iter: int = 30) -> np.ndarray:
        """Remove lens distortion (Newton's method on :meth:`distort`).

        Parameters
        ----------
        xy_dist : array_like, shape (..., 2)
            Distorted normalised coordinates.
        tol : float, optional
            Convergence threshold on the residual of ``distort``, normalised units.
        max_iter : int, optional
            Newton iterations at most.

        Returns
        -------
        ndarray, shape (..., 2)
            Ideal normalised coordinates; NaN where Newton did not converge or converged beyond
            :attr:`max_radius_norm` (outside the domain where the distortion polynomial is
            invertible, where :meth:`project` refuses too).
        """
        xyd = _points(xy_dist, 2, "xy_dist")
        if not self.has_distortion:
            return xyd.copy()
        x = xyd[..., 0].copy()
        y = xyd[..., 1].copy()
        for _ in range(max_iter):
            fxy = self.distort(np.stack([x, y], axis=-1))
            ex = fxy[..., 0] - xyd[..., 0]
            ey = fxy[..., 1] - xyd[..., 1]
            if np.all(np.abs(ex) <= tol) and np.all(np.abs(ey) <= tol):
                break
            a, b, c, d = self._distort_jacobian(x, y)
            det = a * d - b * c
            x = x - (d * ex - b * ey) / det
            y = y - (a * ey - c * ex) / det
        res = self.distort(np.stack([x, y], axis=-1)) - xyd
        bad = ~(np.max(np.abs(res), axis=-1) <= max(tol * 100.0, 1e-12))
        if self.k1 or self.k2 or self.k3:
            # a root beyond the fold is no ray: project refuses it
            bad |= np.hypot(x, y) > self.max_radius_norm
        out = np.stack([x, y], axis=-1)
        out[bad] = np.nan
        return out

    # -- projection -------------------------------------------------------------------------
    @cached_property
    def max_radius_norm(self) -> float:
        """Ideal normalised radius beyond which radial distortion folds back (inf if never).

        The first zero of ``d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)]``, searched out to 3 times
        the normalised radius of the image corners: points beyond it would project to
        plausible but wrong pixels, so :meth:`project` returns NaN for them.
        """
        corner = np.hypot(max(self.cx, self.width - self.cx) / self.fx,
                          max(self.cy, self.height - self.cy) / self.fy)
        r = np.linspace(0.0, 3.0 * corner, 20001)
        r2 = r * r
        slope = 1.0 + r2 * (3.0 * self.k1 + r2 * (5.0 * self.k2 + 7.0 * self.k3 * r2))
        bad = np.nonzero(slope <= 0)[0]
        return float(r[bad[0]]) if bad.size else float("inf")

    def project(self, X_cam) -> np.ndarray:
        """Project camera-frame points to pixels (with distortion).

        Parameters
        ----------
        X_cam : array_like, shape (..., 3)
            Points in the camera frame (any length unit).

        Returns
        -------
        ndarray, shape (..., 2)
            ``(u, v)`` pixels; NaN where ``Z <= 0`` (behind the camera) or beyond
            :attr:`max_radius_norm` (where the distortion polynomial folds back).
        """
        X = _points(X_cam, 3, "X_cam")
        z = X[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = X[..., :2] / np.where(z > 0, z, np.nan)[..., None]
        if self.k1 or self.k2 or self.k3:
            r_lim = self.max_radius_norm
            if np.isfinite(r_lim):
                far = np.hypot(xy[..., 0], xy[..., 1]) > r_lim
                xy = np.where(far[..., None], np.nan, xy)
        xyd = self.distort(xy)
        return np.stack([self.fx * xyd[..., 0] + self.cx, self.fy * xyd[..., 1] + self.cy], -1)

    def unproject(self, uv) -> np.ndarray:
        """Pixels to unit rays in the camera frame.

        Parameters
        ----------
        uv : array_like, shape (..., 2)
            Pixel coordinates.

        Returns
        -------
        ndarray, shape (..., 3)
            Unit direction vectors (``Z > 0``); NaN where undistortion fails.
        """
        uv = _points(uv, 2, "uv")
        xyd = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], -1)
        xy = self.undistort(xyd)
        rays = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    def scaled(self, scale: float, *, width: int | None = None, height: int | None = None):
        """The same lens seen through a uniformly resampled image (pixel size / ``scale``).

        Pixel corner coordinates scale by ``scale`` (the corner-origin convention makes this
        exact: ``u' = scale * u``). Distortion, being normalised, is unchanged.
        """
        w = width if width is not None else round(self.width * scale)
        h = height if height is not None else round(self.height * scale)
        return FrameCamera(w, h, self.fx * scale, self.fy * scale, self.cx * scale,
                           self.cy * scale, self.k1, self.k2, self.k3, self.p1, self.p2)

    # -- interop ----------------------------------------------------------------------------
    def to_opencv(self) -> tuple[np.ndarray, np.ndarray]:
        """``(K, dist)`` for OpenCV (pixel centre at integers: cx, cy shifted by -0.5).

        Returns
        -------
        K : ndarray, shape (3, 3)
        dist : ndarray, shape (5,)
            ``(k1, k2, p1, p2, k3)``.
        """
        K = self.K
        K[0, 2] -= 0.5
        K[1, 2] -= 0.5
        return K, np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    @classmethod
    def from_opencv(cls, K, dist, width: int, height: int) -> FrameCamera:
        """Build from an OpenCV ``K`` and ``distCoeffs`` (4, 5 or more; extras must be 0)."""
        K = np.asarray(K, dtype=float)
        d = np.zeros(5)
        dist = np.ravel(np.asarray(dist, dtype=float))
        if dist.size > 5 and np.any(dist[5:] != 0):
            raise ValueError("only k1, k2, p1, p2, k3 are supported (rational/prism terms != 0)")
        d[: min(dist.size, 5)] = dist[:5]
        if K.shape != (3, 3) or K[0, 1] != 0:
            raise ValueError("K must be a 3x3 calibration matrix without skew")
        return cls(width, height, K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5,
                   k1=d[0], k2=d[1], k3=d[4], p1=d[2], p2=d[3])

    def to_pycolmap(self):
        """A ``pycolmap.Camera`` (``OPENCV`` when k3 = 0, else ``FULL_OPENCV``)."""
        import pycolmap

        if self.k3 == 0.0:
            model = "OPENCV"
            params = [self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2]
        else:
            model = "FULL_OPENCV"
            params = [self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2,
                      self.k3, 0.0, 0.0, 0.0]
        return pycolmap.Camera(model=model, width=self.width, height=self.height,
                               params=params)

    @classmethod
    def from_pycolmap(cls, cam) -> FrameCamera:
        """Build from a ``pycolmap.Camera`` of model PINHOLE, OPENCV or FULL_OPENCV."""
        name = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
        p = [float(v) for v in cam.params]
        if name == "PINHOLE":
            return cls(cam.width, cam.height, *p[:4])
        if name == "OPENCV":
            return cls(cam.width, cam.height, *p[:4], k1=p[4], k2=p[5], p1=p[6], p2=p[7])
        if name == "FULL_OPENCV":
            if any(v != 0.0 for v in p[9:12]):
                raise ValueError("FULL_OPENCV with k4..k6 != 0 is not representable")
            return cls(cam.width, cam.height, *p[:4], k1=p[4], k2=p[5], p1=p[6], p2=p[7],
                       k3=p[8])
        raise ValueError(f"pycolmap camera model {name} is not supported")

    def to_dict(self) -> dict:
        """The sidecar ``camera`` block (``selenofix.image/1``)."""
        d: dict[str, Any] = {"model": "pinhole", "width": self.width, "height": self.height,
                             "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}
        if self.has_distortion:
            d["distortion"] = {"model": "opencv", "k1": self.k1, "k2": self.k2,
                               "k3": self.k3, "p1": self.p1, "p2": self.p2}
        return d

    @classmethod
    def from_dict(cls, d: dict, *, path=None) -> FrameCamera:
        """Inverse of :meth:`to_dict`; InputError naming the key on a bad block."""
        vals = {k: _num(d, k, path) for k in ("width", "height", "fx", "fy", "cx", "cy")}
        dist = d.get("distortion") or {}
        if not isinstance(dist, dict):
            raise InputError(path, "key 'camera.distortion' must be an object")
        model = dist.get("model", "opencv")
        if dist and model not in ("opencv", "brown"):
            raise InputError(path, f"key 'camera.distortion.model' {model!r} is not 'opencv'")
        coeffs = {k: _num(dist, k, path, where="camera.distortion.", default=0.0)
                  for k in ("k1", "k2", "k3", "p1", "p2")}
        try:
            return cls(**vals, **coeffs)
        except ValueError as exc:
            raise InputError(path, f"bad key 'camera': {exc}") from None


def _num(d: dict, key: str, path, *, where: str = "camera.", default=None) -> float:
    if key not in d:
        if default is not None:
            return default
        raise InputError(path, f"missing key '{where}{key}'")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise InputError(path, f"key '{where}{key}' must be a finite number")
    return float(v)


def camera_from_sidecar(camera_dict: dict, *, path=None):
    """Build the camera model a sidecar's ``camera`` block describes.

    Parameters
    ----------
    camera_dict : dict
        The ``camera`` block: ``model`` "pinhole" with ``width, height, fx, fy, cx, cy`` and
        optionally ``distortion`` ``{"model": "opencv", k1, k2, k3, p1, p2}`` ->
        :class:`FrameCamera`; or ``distortion.model`` "apollo_metric" with an
        ``interior_orientation`` block ->
        :class:`pipeline.geometry.apollo_metric.ApolloMetricCamera`.
    path : str or Path, optional
        The sidecar file, for messages.

    Returns
    -------
    FrameCamera or ApolloMetricCamera

    Raises
    ------
    InputError
        Naming the key at fault.
    """
    if not isinstance(camera_dict, dict):
        raise InputError(path, "key 'camera' must be an object")
    model = camera_dict.get("model")
    if model != "pinhole":
        raise InputError(path, f"key 'camera.model' must be 'pinhole', got {model!r}")
    dist = camera_dict.get("distortion") or {}
    if isinstance(dist, dict) and dist.get("model") == "apollo_metric":
        from pipeline.geometry.apollo_metric import ApolloMetricCamera

        return ApolloMetricCamera.from_dict(camera_dict, path=path)
    return FrameCamera.from_dict(camera_dict, path=path)


# --------------------------------------------------------------------------------------------
# Pose
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Pose:
    """Camera pose ``cam_from_world``: ``X_cam = R @ X_world + t`` (km, MOON_ME).

    Parameters
    ----------
    R : array_like, shape (3, 3)
        Rotation world -> camera (orthonormal, det +1 within 1e-6).
    t : array_like, shape (3,)
        Translation, km.
    """

    R: np.ndarray
    t: np.ndarray
    frame: str = field(default="MOON_ME")

    def __post_init__(self):
        R = np.array(self.R, dtype=float)
        t = np.array(self.t, dtype=float)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"R must be (3, 3) and t (3,), got {R.shape} and {t.shape}")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("R is not a rotation matrix")
        R.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @property
    def center_km(self) -> np.ndarray:
        """Camera centre ``C = -R^T t`` in the world frame, km, shape (3,)."""
        return -self.R.T @ self.t

    @classmethod
    def from_center(cls, R, C, *, frame: str = "MOON_ME") -> Pose:
        """Pose from the rotation ``cam_from_world`` and the camera centre ``C`` (km)."""
        R = np.asarray(R, dtype=float)
        C = np.asarray(C, dtype=float)
        if C.shape != (3,):
            raise ValueError(f"C must have shape (3,), got {C.shape}")
        return cls(R, -R @ C, frame)

    def transform(self, X_world) -> np.ndarray:
        """World points (..., 3) km -> camera frame (..., 3) km."""
        X = _points(X_world, 3, "X_world")
        return X @ self.R.T + self.t

    @property
    def boresight_world(self) -> np.ndarray:
        """Unit +z axis of the camera in the world frame, shape (3,)."""
        return self.R[2].copy()

    def to_dict(self) -> dict:
        """``{"frame", "position_km", "cam_from_world_rotation"}`` (sidecar prior keys)."""
        return {"frame": self.frame, "position_km": self.center_km.tolist(),
                "cam_from_world_rotation": self.R.tolist()}

    @classmethod
    def from_dict(cls, d: dict, *, path=None) -> Pose:
        """Inverse of :meth:`to_dict` (also reads a sidecar ``prior`` block)."""
        try:
            R = np.array(d["cam_from_world_rotation"], dtype=float)
            C = np.array(d["position_km"], dtype=float)
            return cls.from_center(R, C, frame=d.get("frame", "MOON_ME"))
        except KeyError as exc:
            raise InputError(path, f"missing key {exc.args[0]!r} in pose") from None
        except ValueError as exc:
            raise InputError(path, f"bad pose: {exc}") from None


# --------------------------------------------------------------------------------------------
# World geometry
# --------------------------------------------------------------------------------------------


def project_world(camera, pose: Pose, X_world) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into an image.

    Parameters
    ----------
    camera : FrameCamera or ApolloMetricCamera
    pose : Pose
    X_world : array_like, shape (N, 3)
        MOON_ME points, km.

    Returns
    -------
    uv : ndarray, shape (N, 2)
        Pixels; NaN for points behind the camera.
    in_front : ndarray of bool, shape (N,)
        ``Z_cam > 0``.
    """
    X = pose.transform(X_world)
    return camera.project(X), X[..., 2] > 0


def rays_world(camera, pose: Pose, uv) -> tuple[np.ndarray, np.ndarray]:
    """Pixels to world rays.

    Parameters
    ----------
    camera : FrameCamera or ApolloMetricCamera
    pose : Pose
    uv : array_like, shape (N, 2)
        Pixels.

    Returns
    -------
    origins : ndarray, shape (N, 3)
        The camera centre, km, repeated.
    dirs : ndarray, shape (N, 3)
        Unit directions in the world frame.
    """
    d_cam = camera.unproject(uv)
    dirs = d_cam @ pose.R  # R^T d for each row
    origins = np.broadcast_to(pose.center_km, dirs.shape).copy()
    return origins, dirs


def intersect_sphere(origins, dirs, *, radius_km: float = R_MOON_KM) -> np.ndarray:
    """First intersection of rays with a sphere centred at the origin.

    Parameters
    ----------
    origins : array_like, shape (N, 3)
        Ray origins, km.
    dirs : array_like, shape (N, 3)
        Ray directions (need not be unit).
    radius_km : float, optional
        Sphere radius, km.

    Returns
    -------
    ndarray, shape (N, 3)
        The nearest intersection at non-negative distance along the ray (the exit point when
        the origin is inside); NaN where the ray misses.
    """
    s = _sphere_distance(origins, dirs, radius_km, nearest=True)
    o = _points(origins, 3, "origins")
    d = _points(dirs, 3, "dirs")
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return o + s[..., None] * d


def _sphere_distance(origins, dirs, radius_km, *, nearest: bool) -> np.ndarray:
    """Distance along unit rays to the sphere (nearest or far root >= 0), NaN on miss."""
    o = _points(origins, 3, "origins")
    d = _points(dirs, 3, "dirs")
    if o.shape != d.shape:
        o, d = np.broadcast_arrays(o, d)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    b = np.sum(o * d, axis=-1)
    c = np.sum(o * o, axis=-1) - radius_km**2
    disc = b * b - c
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(disc)
    s_near = -b - sq
    s_far = -b + sq
    if nearest:
        s = np.where(s_near >= 0, s_near, s_far)
    else:
        s = s_far
    return np.where((disc >= 0) & (s >= 0), s, np.nan)


def _dem_height_range(dem) -> tuple[float, float]:
    rng = getattr(dem, "height_range_km", None)
    if rng is not None and not callable(rng):
        return float(rng[0]), float(rng[1])
    if hasattr(dem, "grid"):
        h = np.asarray(dem.grid()[2], dtype=float)
        if np.any(np.isfinite(h)):
            return float(np.nanmin(h)), float(np.nanmax(h))
    return -10.0, 11.0


def _dem_step_km(dem, radius_km) -> float:
    size = getattr(dem, "pixel_size_km", None)
    if size is not None and not callable(size) and size > 0:
        return float(size) / 2.0
    if hasattr(dem, "grid"):
        lat = np.asarray(dem.grid()[0], dtype=float)
        if lat.size > 1:
            return float(np.abs(lat[1] - lat[0]) * np.pi / 180.0 * radius_km / 2.0)
    return 0.5


def intersect_dem(origins, dirs, dem, *, radius_km: float = R_MOON_KM,
                  height_range_km: tuple[float, float] | None = None,
                  step_km: float | None = None, tol_km: float = 1e-6,
                  max_iter: int = 80, missing_height_km: float | None = 0.0) -> np.ndarray:
    """First intersection of rays with a DEM surface ``|X| = R + h(lat, lon)``.

    The ray is marched in steps of ``step_km`` through the shell between the lowest and the
    highest DEM height, from where it enters the outer sphere to where it meets the inner
    one (or leaves the shell again); the first sign change of
    ``g(s) = |X(s)| - R - h(lat(s), lon(s))`` is then refined by a safeguarded secant
    (Illinois regula falsi), so grazing, oblique rays are handled as well as nadir ones.

    Parameters
    ----------
    origins : array_like, shape (N, 3)
        Ray origins (outside the surface), km, MOON_ME.
    dirs : array_like, shape (N, 3)
        Ray directions.
    dem : object
        Anything with ``height_km(lat_deg, lon_deg) -> ndarray`` (km above ``radius_km``);
        :class:`pipeline.geometry.dem.Dem`. Its ``height_range_km`` and ``pixel_size_km`` (or
        ``grid()``) give the default height range and step.
    radius_km : float, optional
        Reference sphere of the heights, km.
    height_range_km : (float, float), optional
        Lowest and highest surface heights, km; default from ``dem.grid()`` (else -10, 11).
    step_km : float, optional
        Marching step, km; default half a DEM cell (else 0.5 km).
    tol_km : float, optional
        Stop when the bracket or ``|g|`` is below this, km.
    max_iter : int, optional
        Refinement iterations at most.
    missing_height_km : float or None, optional
        Height used where the DEM gives NaN (outside it, no data); None propagates NaN
        (those rays then give NaN).

    Returns
    -------
    ndarray, shape (N, 3)
        Surface points, km; NaN where the ray misses the surface.
    """
    o = _points(origins, 3, "origins")
    d = _points(dirs, 3, "dirs")
    o, d = np.broadcast_arrays(o, d)
    shape = o.shape
    o = o.reshape(-1, 3)
    d = d.reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    h_lo, h_hi = height_range_km if height_range_km is not None else _dem_height_range(dem)
    if not h_hi >= h_lo:
        raise ValueError("height_range_km must be (low, high) with low <= high")
    margin = 1e-3
    step = float(step_km) if step_km is not None else _dem_step_km(dem, radius_km)
    if not step > 0:
        raise ValueError("step_km must be positive")

    def g(s, idx):
        X = o[idx] + s[:, None] * d[idx]
        lat, lon, hr = xyz_to_latlon(X, radius_km=radius_km)
        h = np.asarray(dem.height_km(lat, lon), dtype=float)
        if missing_height_km is not None:
            h = np.where(np.isfinite(h), h, missing_height_km)
        return hr - h

    r_out = radius_km + h_hi + margin
    r_in = radius_km + h_lo - margin
    inside = np.sum(o * o, axis=-1) <= r_out**2
    s_entry = np.where(inside, 0.0, _sphere_distance(o, d, r_out, nearest=True))
    s_inner = _sphere_distance(o, d, r_in, nearest=True)
    s_exit = np.where(np.isfinite(s_inner), s_inner, _sphere_distance(o, d, r_out, nearest=False))
    result = np.full(o.shape, np.nan)
    ok = np.isfinite(s_entry) & np.isfinite(s_exit)
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return result.reshape(shape)
    s_a = s_entry[idx].copy()
    g_a = g(s_a, idx)
    lo = np.full(o.shape[0], np.nan)
    hi = np.full(o.shape[0], np.nan)
    glo = np.full(o.shape[0], np.nan)
    ghi = np.full(o.shape[0], np.nan)
    # points that start at or under the surface: the bracket is degenerate at s_entry
    under = g_a <= 0
    lo[idx[under]] = hi[idx[under]] = s_a[under]
    glo[idx[under]] = ghi[idx[under]] = 0.0
    act = idx[~under & np.isfinite(g_a)]
    s_prev = s_a[~under & np.isfinite(g_a)]
    g_prev = g_a[~under & np.isfinite(g_a)]
    while act.size:
        s_next = np.minimum(s_prev + step, s_exit[act])
        g_next = g(s_next, act)
        hit = g_next <= 0
        lo[act[hit]], hi[act[hit]] = s_prev[hit], s_next[hit]
        glo[act[hit]], ghi[act[hit]] = g_prev[hit], g_next[hit]
        done = hit | (s_next >= s_exit[act]) | ~np.isfinite(g_next)
        act, s_prev, g_prev = act[~done], s_next[~done], g_next[~done]
    br = np.nonzero(np.isfinite(lo))[0]
    a, b, ga, gb = lo[br], hi[br], glo[br], ghi[br]
    side = np.zeros(br.size, dtype=int)
    for _ in range(max_iter):
        conv = (b - a <= tol_km) | (np.abs(gb) <= tol_km * 1e-3)
        if np.all(conv):
            break
        denom = ga - gb
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(denom != 0, (a * gb - b * ga) / (gb - ga), 0.5 * (a + b))
        s = np.where((s > a) & (s < b), s, 0.5 * (a + b))
        gs = g(s, br)
        gs = np.where(np.isfinite(gs), gs, 0.0)
        above = gs > 0
        # Illinois: halve the retained end's value when the same end is kept twice
        a_new = np.where(above, s, a)
        ga_new = np.where(above, gs, np.where(side == -1, ga * 0.5, ga))
        b_new = np.where(above, b, s)
        gb_new = np.where(above, np.where(side == 1, gb * 0.5, gb), gs)
        side = np.where(above, 1, -1)
        a = np.where(conv, a, a_new)
        b = np.where(conv, b, b_new)
        ga = np.where(conv, ga, ga_new)
        gb = np.where(conv, gb, gb_new)
    s_hit = np.where(gb == 0, b, np.where(ga == 0, a, (a * gb - b * ga) / (gb - ga)))
    s_hit = np.where((s_hit >= a) & (s_hit <= b), s_hit, 0.5 * (a + b))
    result[br] = o[br] + s_hit[:, None] * d[br]
    return result.reshape(shape)


def image_border_uv(width: int, height: int, *, n_edge: int = 16) -> np.ndarray:
    """Points along the image border, clockwise in the image from the top-left corner.

    Returns
    -------
    ndarray, shape (4 * n_edge, 2)
        ``(u, v)`` pixels on the outer edges of the image (corners included once).
    """
    if n_edge < 1:
        raise ValueError("n_edge must be >= 1")
    t = np.arange(n_edge) / n_edge
    W, H = float(width), float(height)
    top = np.stack([t * W, np.zeros_like(t)], -1)
    right = np.stack([np.full_like(t, W), t * H], -1)
    bottom = np.stack([W - t * W, np.full_like(t, H)], -1)
    left = np.stack([np.zeros_like(t), H - t * H], -1)
    return np.concatenate([top, right, bottom, left])


def footprint(camera, pose: Pose, *, n_edge: int = 16, dem=None,
              radius_km: float = R_MOON_KM) -> tuple[np.ndarray, np.ndarray]:
    """Ground footprint of an image: its border rays met with the Moon.

    Parameters
    ----------
    camera : FrameCamera or ApolloMetricCamera
    pose : Pose
    n_edge : int, optional
        Points per image side.
    dem : Dem, optional
        Surface to intersect (:func:`intersect_dem`); the sphere when None.
    radius_km : float, optional
        Reference sphere, km.

    Returns
    -------
    latlon_deg : ndarray, shape (M, 2)
        Polygon vertices ``(lat, lon)`` in degrees (lon in [-180, 180)), in the image's
        clockwise border order; rays that miss the Moon (limb in view) are left out.
    X : ndarray, shape (M, 3)
        The same vertices in MOON_ME, km.

    Raises
    ------
    ValueError
        When fewer than 3 border rays meet the Moon.
    """
    uv = image_border_uv(camera.width, camera.height, n_edge=n_edge)
    o, d = rays_world(camera, pose, uv)
    X = intersect_sphere(o, d, radius_km=radius_km) if dem is None else \
        intersect_dem(o, d, dem, radius_km=radius_km)
    ok = np.all(np.isfinite(X), axis=-1)
    if ok.sum() < 3:
        raise ValueError("footprint: fewer than 3 image border rays meet the Moon")
    X = X[ok]
    lat, lon, _ = xyz_to_latlon(X, radius_km=radius_km)
    return np.stack([lat, lon], -1), X


def ground_sample_distance_km(camera, pose: Pose, *, uv=None, dem=None,
                              radius_km: float = R_MOON_KM) -> float:
    """Ground distance one pixel spans, km, at a pixel (default the image centre).

    The mean of the ground distances from ``uv`` to ``uv + (1, 0)`` and to ``uv + (0, 1)``,
    on the sphere (or the DEM).

    Returns
    -------
    float
        km per pixel; NaN when the ray misses the Moon.
    """
    if uv is None:
        uv = (camera.width / 2.0, camera.height / 2.0)
    uv = np.asarray(uv, dtype=float).reshape(2)
    pts = np.array([uv, uv + (1.0, 0.0), uv + (0.0, 1.0)])
    o, d = rays_world(camera, pose, pts)
    X = intersect_sphere(o, d, radius_km=radius_km) if dem is None else \
        intersect_dem(o, d, dem, radius_km=radius_km)
    return float(0.5 * (np.linalg.norm(X[1] - X[0]) + np.linalg.norm(X[2] - X[0])))


def sun_direction_in_image(project, ground_km, sun_direction, *, step_km: float = 1.0):
    """Azimuth and elevation of the Sun seen from a ground point, expressed in the image.

    Parameters
    ----------
    project : callable
        ``project(X_world (N, 3)) -> uv (N, 2)``: world (ME, km) to image pixels.
    ground_km : array_like, shape (3,)
        A ground point (ME, km), e.g. the image centre's ground point.
    sun_direction : array_like, shape (3,)
        Unit vector from the Moon's centre towards the Sun (ME).
    step_km : float, optional
        Length of the horizontal step towards the Sun used to find its image direction.

    Returns
    -------
    azimuth_deg : float
        Angle of the image vector pointing towards the Sun, ``atan2(dv, du)``.
    elevation_deg : float
        The Sun's elevation above the local horizontal (sphere), degrees.
    """
    g = np.asarray(ground_km, float).reshape(3)
    s = np.asarray(sun_direction, float).reshape(3)
    s = s / np.linalg.norm(s)
    up = g / np.linalg.norm(g)
    elev = math.degrees(math.asin(float(np.clip(up @ s, -1, 1))))
    horiz = s - (s @ up) * up
    nh = np.linalg.norm(horiz)
    if nh < 1e-9:
        return 0.0, elev
    horiz /= nh
    uv = np.asarray(project(np.stack([g, g + step_km * horiz])), float)
    d = uv[1] - uv[0]
    return math.degrees(math.atan2(d[1], d[0])), elev


def ideal_intrinsics(camera) -> np.ndarray:
    """The ideal pinhole ``K`` resection works in: the camera's own when it has one, else the
    zero-skew linearisation of its projection at the boresight (e.g. the Apollo Metric camera).

    Any such K is valid: detections are mapped to it through the camera's own ``unproject``.
    """
    K = getattr(camera, "K", None)
    if K is not None:
        return np.asarray(K, dtype=float)
    h = 1e-4
    pts = np.array([[0, 0, 1.0], [h, 0, 1.0], [-h, 0, 1.0], [0, h, 1.0], [0, -h, 1.0]])
    uv = np.asarray(camera.project(pts), dtype=float)
    fx = (uv[1, 0] - uv[2, 0]) / (2 * h)
    fy = (uv[3, 1] - uv[4, 1]) / (2 * h)
    if not (np.isfinite(fx) and np.isfinite(fy) and fx > 0 and fy > 0):
        raise ValueError(f"camera model {type(camera).__name__}: no usable pinhole K")
    return np.array([[fx, 0.0, uv[0, 0]], [0.0, fy, uv[0, 1]], [0.0, 0.0, 1.0]])


def ideal_pixels(camera, K: np.ndarray, uv_raw: np.ndarray) -> np.ndarray:
    """Raw image pixels (N, 2) mapped to ideal pinhole pixels of ``K`` (N, 2) through the
    camera's own ``unproject``; a pixel the camera cannot unproject goes far away (-1e9), where
    nothing matches it."""
    uv_raw = np.asarray(uv_raw, dtype=float).reshape(-1, 2)
    if len(uv_raw) == 0:
        return uv_raw.copy()
    rays = camera.unproject(uv_raw)
    xy = rays[:, :2] / rays[:, 2:3]
    uv = xy @ K[:2, :2].T + K[:2, 2]
    uv[~np.all(np.isfinite(uv), axis=1)] = -1e9
    return uv


def footprint_reach_km(center_km, K, width: int, height: int, *, extra_km: float,
                       cam_from_world=None, tilt_deg: float = 0.0,
                       radius_km: float = R_MOON_KM) -> float:
    """Ground distance from the sub-camera point to the image's farthest edge, plus margins, km.

    Parameters
    ----------
    center_km : (3,) camera centre, ME km; K : (3, 3); width, height : int
    extra_km : float
        Added to the distance (the position prior's uncertainty).
    cam_from_world : (3, 3), optional
        The camera's attitude (the prior's in tracking mode). The corners and edge midpoints
        are cast onto the sphere at that attitude: a view tilted off nadir reaches farther on
        its far side than a nadir one (a ray that misses the sphere counts as reaching the
        horizon). Without it, a nadir view tilted by up to ``tilt_deg`` in any direction.
    tilt_deg : float, optional
    radius_km : float, optional
        The Moon's radius (``body.radius_km``).

    Returns
    -------
    float
        1.5 x that distance (the attitude's and the relief's margin) + ``extra_km``.
    """
    C = np.asarray(center_km, float)
    rc = float(np.linalg.norm(C))
    alt = max(rc - radius_km, 1.0)
    horizon = radius_km * math.acos(min(radius_km / max(rc, radius_km + 1.0), 1.0))
    if cam_from_world is None:
        half = np.arctan(np.hypot(width, height) / 2.0 / K[0, 0]) + np.radians(tilt_deg)
        return min(alt * np.tan(min(half, np.radians(80.0))), horizon) * 1.5 + extra_km
    u = np.array([0.0, width / 2.0, width, width, width, width / 2.0, 0.0, 0.0])
    v = np.array([0.0, 0.0, 0.0, height / 2.0, height, height, height, height / 2.0])
    d = (np.asarray(cam_from_world, float).T @ np.linalg.solve(
        K, np.vstack([u, v, np.ones_like(u)]))).T
    # NaN where a ray misses
    X = intersect_sphere(np.broadcast_to(C, d.shape), d, radius_km=radius_km)
    ang = np.arccos(np.clip(X @ C / (np.linalg.norm(X, axis=1) * rc), -1.0, 1.0))
    dist = np.where(np.isfinite(ang), radius_km * ang, horizon)
    return float(np.max(dist)) * 1.5 + extra_km
