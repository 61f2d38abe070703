"""The Apollo 15/16/17 Metric (mapping) camera as ISIS models it.

A 76 mm frame camera whose film was scanned at 5 um (22900 x 22900 px). Pixel -> ray:

1. rendering pixel ``(u, v)`` (any crop or resampling of the scan, this project's pixel
   convention) -> scan ("alpha") pixel through the ISIS ``AlphaCube`` group:
   ``s_alpha = AlphaStartingSample + u * (AlphaEndingSample - AlphaStartingSample) /
   BetaSamples`` (ISIS samples are 1-based with pixel centres at integers, so u = s - 0.5);
2. scan pixel -> distorted focal-plane mm through the ISIS interior orientation
   ``x = TRANSX[0] + TRANSX[1] (s - s0) + TRANSX[2] (l - l0)`` (y likewise with TRANSY), with
   the detector origin ``(s0, l0) = (22900 / 2, 22900 / 2)`` as ``ApolloMetricCamera.cpp``
   sets it; or, instead of 1-2, an affine fitted to measured fiducial/reseau marks
   (:func:`fit_interior_orientation`);
3. distorted -> undistorted focal plane (ISIS ``ApolloMetricDistortionMap``, radial OD_K and
   the calibration report's one-direction decentering term)::

       x = x_d - xp,  y = y_d - yp,  r2 = x^2 + y^2
       x_u = x (1 + k1 r2 + k2 r2^2 + k3 r2^3) - (j1 r2 + j2 r2^2) sin(t0)
       y_u = y (1 + k1 r2 + k2 r2^2 + k3 r2^3) + (j1 r2 + j2 r2^2) cos(t0)

   with (xp, yp) = INS_PP, (k1, k2, k3) = INS_OD_K, (j1, j2, t0) = INS_DECENTER;
4. the ISIS look vector in the instrument frame is ``(x_u, y_u, -f)`` (the distortion map is
   built with z direction -1): ISIS's focal plane x grows to the left of the image
   (TRANSX[1] < 0), y downwards, boresight along -z. This project's camera frame (+x right,
   +y down, +z forward) is ``diag(-1, 1, -1)`` times the ISIS frame
   (:data:`CAM_FROM_ISIS_INSTRUMENT`), so the ray is ``(-x_u, y_u, f)``.

Projection inverts each step (Newton's method for the distortion).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.core.errors import InputError

__all__ = [
    "CAM_FROM_ISIS_INSTRUMENT",
    "FOCAL_LENGTH_MM",
    "PIXEL_PITCH_MM",
    "SCAN_PIXELS",
    "AlphaCube",
    "ApolloMetricDistortion",
    "ApolloMetricCamera",
    "fit_interior_orientation",
]

#: Rotation from the ISIS Apollo Metric instrument frame to this project's camera frame.
CAM_FROM_ISIS_INSTRUMENT = np.diag([-1.0, 1.0, -1.0])
#: Calibrated focal length, mm (apollo15 IK ``INS-915240_FOCAL_LENGTH``).
FOCAL_LENGTH_MM = 76.054
#: Scan pixel pitch, mm.
PIXEL_PITCH_MM = 0.005
#: Size of the full film scan, px (both axes).
SCAN_PIXELS = 22900


@dataclass(frozen=True)
class AlphaCube:
    """ISIS ``AlphaCube``: how a rendering's pixels ("beta") map onto the full scan ("alpha").

    Values as in the label (ISIS 1-based, pixel edges at half-integers): the whole 22900 px
    scan resampled to 1012 px is ``AlphaCube(22900, 22900, 0.5, 0.5, 22900.5, 22900.5, 1012,
    1012)``.
    """

    alpha_samples: int
    alpha_lines: int
    alpha_starting_sample: float
    alpha_starting_line: float
    alpha_ending_sample: float
    alpha_ending_line: float
    beta_samples: int
    beta_lines: int

    @classmethod
    def identity(cls, samples: int = SCAN_PIXELS, lines: int = SCAN_PIXELS) -> AlphaCube:
        """The full scan itself."""
        return cls(samples, lines, 0.5, 0.5, samples + 0.5, lines + 0.5, samples, lines)

    @classmethod
    def full_frame(cls, width: int, height: int, *, samples: int = SCAN_PIXELS,
                   lines: int = SCAN_PIXELS) -> AlphaCube:
        """The whole scan resampled uniformly to ``width`` x ``height`` px."""
        return cls(samples, lines, 0.5, 0.5, samples + 0.5, lines + 0.5, width, height)

    @classmethod
    def from_dict(cls, group: dict) -> AlphaCube:
        """From an ISIS ``AlphaCube`` group or :meth:`to_dict` (a mapping of its keywords)."""
        return cls(**_alpha_kwargs(group))

    @property
    def scale(self) -> tuple[float, float]:
        """Alpha pixels per beta pixel (sample, line)."""
        return ((self.alpha_ending_sample - self.alpha_starting_sample) / self.beta_samples,
                (self.alpha_ending_line - self.alpha_starting_line) / self.beta_lines)

    def beta_to_alpha_isis(self, uv) -> np.ndarray:
        """Rendering pixels (project convention) -> ISIS 1-based scan ``(sample, line)``."""
        uv = np.asarray(uv, dtype=float)
        ss, sl = self.scale
        return np.stack([self.alpha_starting_sample + uv[..., 0] * ss,
                         self.alpha_starting_line + uv[..., 1] * sl], -1)

    def matrix(self) -> np.ndarray:
        """(3, 3) affine: rendering ``(u, v, 1)`` -> ISIS scan ``(sample, line, 1)``."""
        ss, sl = self.scale
        return np.array([[ss, 0.0, self.alpha_starting_sample],
                         [0.0, sl, self.alpha_starting_line], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """Keyword names as in the ISIS label."""
        return {"AlphaSamples": self.alpha_samples, "AlphaLines": self.alpha_lines,
                "AlphaStartingSample": self.alpha_starting_sample,
                "AlphaStartingLine": self.alpha_starting_line,
                "AlphaEndingSample": self.alpha_ending_sample,
                "AlphaEndingLine": self.alpha_ending_line,
                "BetaSamples": self.beta_samples, "BetaLines": self.beta_lines}


def isis_focal_plane_matrix(transx, transy, *, detector_origin=(SCAN_PIXELS / 2.0,
                                                                  SCAN_PIXELS / 2.0)):
    """(3, 3) affine: ISIS scan ``(sample, line, 1)`` -> distorted focal plane ``(x, y, 1)`` mm.

    Parameters
    ----------
    transx, transy : array_like, shape (3,)
        ISIS NaifKeywords ``INS<code>_TRANSX`` / ``_TRANSY``:
        ``x = tx0 + tx1 (s - s0) + tx2 (l - l0)``.
    detector_origin : (float, float), optional
        ``(s0, l0)``, ISIS 1-based; ``ApolloMetricCamera`` uses half the scan size.
    """
    tx = np.asarray(transx, dtype=float).reshape(3)
    ty = np.asarray(transy, dtype=float).reshape(3)
    s0, l0 = detector_origin
    return np.array([[tx[1], tx[2], tx[0] - tx[1] * s0 - tx[2] * l0],
                     [ty[1], ty[2], ty[0] - ty[1] * s0 - ty[2] * l0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class ApolloMetricDistortion:
    """ISIS ``ApolloMetricDistortionMap`` (focal-plane millimetres).

    Parameters
    ----------
    pp_mm : (float, float)
        Principal point (xp, yp) in ISIS focal-plane mm (``INS_PP``).
    od_k : (float, float, float)
        Radial k1 (mm^-2), k2 (mm^-4), k3 (mm^-6) (``INS_OD_K``).
    decenter : (float, float, float)
        j1 (mm^-1), j2 (mm^-3) and the direction angle t0 (rad) (``INS_DECENTER``).
    """

    pp_mm: tuple[float, float] = (0.0, 0.0)
    od_k: tuple[float, float, float] = (0.0, 0.0, 0.0)
    decenter: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def undistort_mm(self, xy_d) -> np.ndarray:
        """Distorted focal plane (..., 2) mm -> undistorted, relative to the principal point."""
        xy_d = np.asarray(xy_d, dtype=float)
        x = xy_d[..., 0] - self.pp_mm[0]
        y = xy_d[..., 1] - self.pp_mm[1]
        k1, k2, k3 = self.od_k
        j1, j2, t0 = self.decenter
        rr = x * x + y * y
        dr = 1.0 + rr * (k1 + rr * (k2 + rr * k3))
        dt = rr * (j1 + rr * j2)
        return np.stack([dr * x - dt * np.sin(t0), dr * y + dt * np.cos(t0)], -1)

    def distort_mm(self, xy_u, *, tol_mm: float = 1e-13, max_iter: int = 30) -> np.ndarray:
        """Undistorted focal plane (..., 2) mm -> distorted (Newton on :meth:`undistort_mm`).

        Converges to ``tol_mm`` (ISIS's own fixed-point loop stops at 1e-6 mm); NaN where it
        does not.
        """
        xy_u = np.asarray(xy_u, dtype=float)
        k1, k2, k3 = self.od_k
        j1, j2, t0 = self.decenter
        st, ct = np.sin(t0), np.cos(t0)
        x = xy_u[..., 0].copy()
        y = xy_u[..., 1].copy()
        for _ in range(max_iter):
            rr = x * x + y * y
            dr = 1.0 + rr * (k1 + rr * (k2 + rr * k3))
            ddr = k1 + rr * (2.0 * k2 + 3.0 * k3 * rr)  # d dr / d rr
            dt = rr * (j1 + rr * j2)
            ddt = j1 + 2.0 * j2 * rr
            ex = dr * x - dt * st - xy_u[..., 0]
            ey = dr * y + dt * ct - xy_u[..., 1]
            if np.all(np.abs(ex) <= tol_mm) and np.all(np.abs(ey) <= tol_mm):
                break
            a = dr + 2.0 * x * x * ddr - 2.0 * x * ddt * st
            b = 2.0 * x * y * ddr - 2.0 * y * ddt * st
            c = 2.0 * x * y * ddr + 2.0 * x * ddt * ct
            d = dr + 2.0 * y * y * ddr + 2.0 * y * ddt * ct
            det = a * d - b * c
            x = x - (d * ex - b * ey) / det
            y = y - (a * ey - c * ex) / det
        out = np.stack([x + self.pp_mm[0], y + self.pp_mm[1]], -1)
        bad = ~(np.max(np.abs(self.undistort_mm(out) - xy_u), axis=-1) <= max(tol_mm * 100,
                                                                                1e-11))
        out[bad] = np.nan
        return out

    def to_dict(self) -> dict:
        """Sidecar ``distortion`` block."""
        return {"model": "apollo_metric", "pp_mm": list(self.pp_mm), "od_k": list(self.od_k),
                "decenter": list(self.decenter)}


def fit_interior_orientation(uv_px, xy_mm) -> tuple[np.ndarray, np.ndarray]:
    """Fit the affine interior orientation pixel -> focal-plane mm to fiducial/reseau marks.

    Parameters
    ----------
    uv_px : array_like, shape (N, 2)
        Measured mark positions in the rendering, px (project convention), N >= 3.
    xy_mm : array_like, shape (N, 2)
        Their calibrated focal-plane coordinates, mm (ISIS focal-plane axes).

    Returns
    -------
    px_to_mm : ndarray, shape (2, 3)
        ``[x, y] = px_to_mm @ [u, v, 1]`` (least squares).
    residuals_mm : ndarray, shape (N, 2)
        Fitted minus given focal-plane coordinates, mm.
    """
    from skimage.transform import AffineTransform

    uv = np.asarray(uv_px, dtype=float)
    xy = np.asarray(xy_mm, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2 or uv.shape != xy.shape or uv.shape[0] < 3:
        raise ValueError(f"uv_px and xy_mm must both be (N>=3, 2), got {uv.shape}, {xy.shape}")
    tf = AffineTransform.from_estimate(uv, xy) if hasattr(AffineTransform, "from_estimate") \
        else None
    if tf is None:
        tf = AffineTransform()
        if not tf.estimate(uv, xy):
            raise ValueError("interior orientation fit failed (degenerate marks)")
    elif not tf:
        raise ValueError("interior orientation fit failed (degenerate marks)")
    A = np.asarray(tf.params)[:2].copy()
    return A, (uv @ A[:, :2].T + A[:, 2]) - xy


class ApolloMetricCamera:
    """Apollo Metric camera for one rendering (crop cube, full scan or resampled PNG).

    Parameters
    ----------
    width, height : int
        Rendering size, px.
    px_to_mm : array_like, shape (2, 3)
        Rendering pixel (project convention) -> distorted ISIS focal plane mm.
    focal_length_mm : float
        Calibrated focal length, mm.
    distortion : ApolloMetricDistortion
    source : dict, optional
        How ``px_to_mm`` was obtained (ISIS TRANSX/Y + AlphaCube, or a fiducial fit), kept in
        :meth:`to_dict`.

    Attributes
    ----------
    fx, fy, cx, cy : float
        The equivalent pinhole (linear part, principal point at PP): exact up to distortion
        and to any skew of ``px_to_mm``.
    """

    def __init__(self, width: int, height: int, px_to_mm, *,
                 focal_length_mm: float = FOCAL_LENGTH_MM,
                 distortion: ApolloMetricDistortion | None = None,
                 source: dict | None = None):
        A = np.asarray(px_to_mm, dtype=float)
        if A.shape != (2, 3) or not np.all(np.isfinite(A)):
            raise ValueError(f"px_to_mm must be a finite (2, 3) affine, got {A.shape}")
        if abs(np.linalg.det(A[:, :2])) < 1e-30:
            raise ValueError("px_to_mm is singular")
        if not focal_length_mm > 0:
            raise ValueError("focal_length_mm must be positive")
        self.width = int(width)
        self.height = int(height)
        self.px_to_mm = A
        self.focal_length_mm = float(focal_length_mm)
        self.distortion = distortion or ApolloMetricDistortion()
        self.source = dict(source or {})
        M = np.vstack([A, [0.0, 0.0, 1.0]])
        self._mm_to_px = np.linalg.inv(M)[:2]
        # equivalent pinhole: camera x = -x_isis, y = y_isis
        pp = np.asarray(self.distortion.pp_mm)
        c = self._mm_to_px @ np.array([pp[0], pp[1], 1.0])
        J = self._mm_to_px[:, :2] @ np.diag([-1.0, 1.0]) * self.focal_length_mm
        self.fx, self.fy = float(J[0, 0]), float(J[1, 1])
        self.cx, self.cy = float(c[0]), float(c[1])

    # -- constructors -------------------------------------------------------------------------
    @classmethod
    def from_naif_keywords(cls, naif: dict, alpha: AlphaCube, *, ik_code: int = -915240,
                           width: int | None = None, height: int | None = None):
        """From an ISIS ``NaifKeywords`` object and the rendering's ``AlphaCube``.

        Parameters
        ----------
        naif : dict
            Keywords ``INS<code>_FOCAL_LENGTH, _TRANSX, _TRANSY, _PP, _OD_K, _DECENTER``.
        alpha : AlphaCube
            Rendering -> scan mapping (``AlphaCube.identity()`` for the scan itself).
        ik_code : int, optional
            NAIF instrument code (-915240 Apollo 15, -916240 Apollo 16, -917240 Apollo 17).
        width, height : int, optional
            Rendering size; default ``alpha.beta_samples`` / ``beta_lines``.
        """
        key = f"INS{ik_code}_"

        def get(name):
            try:
                return naif[key + name]
            except KeyError:
                raise InputError(None, f"NaifKeywords lack {key + name}") from None

        origin = (alpha.alpha_samples / 2.0, alpha.alpha_lines / 2.0)
        F = isis_focal_plane_matrix(get("TRANSX"), get("TRANSY"), detector_origin=origin)
        A = (F @ alpha.matrix())[:2]
        dist = ApolloMetricDistortion(tuple(float(v) for v in get("PP")),
                                      tuple(float(v) for v in get("OD_K")),
                                      tuple(float(v) for v in get("DECENTER")))
        src = {"kind": "isis_naif", "ik_code": ik_code,
               "transx": [float(v) for v in get("TRANSX")],
               "transy": [float(v) for v in get("TRANSY")],
               "detector_origin": list(origin), "alpha_cube": alpha.to_dict()}
        return cls(width or alpha.beta_samples, height or alpha.beta_lines, A,
                   focal_length_mm=float(get("FOCAL_LENGTH")), distortion=dist, source=src)

    def for_rendering(self, alpha_new: AlphaCube, *, width: int | None = None,
                      height: int | None = None) -> ApolloMetricCamera:
        """The same exposure seen through another rendering (needs ``source.alpha_cube``)."""
        old = self.source.get("alpha_cube")
        if old is None:
            raise ValueError("this camera does not record its AlphaCube")
        old_m = AlphaCube.from_dict(old).matrix()
        A = np.vstack([self.px_to_mm, [0, 0, 1]]) @ np.linalg.inv(old_m) @ alpha_new.matrix()
        src = dict(self.source, alpha_cube=alpha_new.to_dict())
        return ApolloMetricCamera(width or alpha_new.beta_samples,
                                  height or alpha_new.beta_lines, A[:2],
                                  focal_length_mm=self.focal_length_mm,
                                  distortion=self.distortion, source=src)

    def with_fiducials(self, uv_px, xy_mm) -> tuple[ApolloMetricCamera, np.ndarray]:
        """This camera with its interior orientation re-fitted to measured marks.

        Parameters
        ----------
        uv_px : array_like, shape (N, 2)
            Measured fiducial/reseau positions in this rendering, px.
        xy_mm : array_like, shape (N, 2)
            Their calibrated ISIS focal-plane coordinates, mm.

        Returns
        -------
        camera : ApolloMetricCamera
            Same lens and distortion, ``px_to_mm`` from :func:`fit_interior_orientation`.
        residuals_mm : ndarray, shape (N, 2)
        """
        A, res = fit_interior_orientation(uv_px, xy_mm)
        rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
        src = {"kind": "fiducial_fit", "n_marks": int(len(res)), "rms_mm": rms,
               "previous": self.source}
        return ApolloMetricCamera(self.width, self.height, A,
                                  focal_length_mm=self.focal_length_mm,
                                  distortion=self.distortion, source=src), res

    # -- geometry -----------------------------------------------------------------------------
    def pixel_to_focal_mm(self, uv) -> np.ndarray:
        """Rendering pixels (..., 2) -> distorted ISIS focal-plane mm (..., 2)."""
        uv = np.asarray(uv, dtype=float)
        return uv @ self.px_to_mm[:, :2].T + self.px_to_mm[:, 2]

    def focal_mm_to_pixel(self, xy_mm) -> np.ndarray:
        """Distorted ISIS focal-plane mm (..., 2) -> rendering pixels (..., 2)."""
        xy = np.asarray(xy_mm, dtype=float)
        return xy @ self._mm_to_px[:, :2].T + self._mm_to_px[:, 2]

    def distort(self, xy_norm) -> np.ndarray:
        """Ideal normalised camera coordinates (X/Z, Y/Z) (..., 2) -> distorted ones.

        "Distorted normalised" means the distorted focal-plane point divided by f, in this
        project's axes: ``(-x_d, y_d) / f`` (principal-point offset included).
        """
        xy = np.asarray(xy_norm, dtype=float)
        f = self.focal_length_mm
        xu = np.stack([-xy[..., 0] * f, xy[..., 1] * f], -1)
        xd = self.distortion.distort_mm(xu)
        return np.stack([-xd[..., 0] / f, xd[..., 1] / f], -1)

    def undistort(self, xy_dist) -> np.ndarray:
        """Inverse of :meth:`distort`."""
        xy = np.asarray(xy_dist, dtype=float)
        f = self.focal_length_mm
        xu = self.distortion.undistort_mm(np.stack([-xy[..., 0] * f, xy[..., 1] * f], -1))
        return np.stack([-xu[..., 0] / f, xu[..., 1] / f], -1)

    def project(self, X_cam) -> np.ndarray:
        """Camera-frame points (..., 3) -> rendering pixels (..., 2); NaN behind the camera."""
        X = np.asarray(X_cam, dtype=float)
        if X.ndim == 0 or X.shape[-1] != 3:
            raise ValueError(f"X_cam must have shape (..., 3), got {X.shape}")
        z = X[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            zz = np.where(z > 0, z, np.nan)
            xu = np.stack([-X[..., 0] / zz, X[..., 1] / zz], -1) * self.focal_length_mm
        return self.focal_mm_to_pixel(self.distortion.distort_mm(xu))

    def unproject(self, uv) -> np.ndarray:
        """Rendering pixels (..., 2) -> unit rays (..., 3) in the camera frame."""
        uv = np.asarray(uv, dtype=float)
        if uv.ndim == 0 or uv.shape[-1] != 2:
            raise ValueError(f"uv must have shape (..., 2), got {uv.shape}")
        xu = self.distortion.undistort_mm(self.pixel_to_focal_mm(uv))
        rays = np.stack([-xu[..., 0], xu[..., 1],
                         np.full(xu.shape[:-1], self.focal_length_mm)], -1)
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    # -- serialisation -------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Sidecar ``camera`` block: the pinhole keys plus distortion and interior orientation."""
        return {"model": "pinhole", "width": self.width, "height": self.height,
                "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "distortion": self.distortion.to_dict(),
                "interior_orientation": {"model": "affine", "frame": "isis_focal_plane_mm",
                                         "px_to_mm": self.px_to_mm.tolist(),
                                         "focal_length_mm": self.focal_length_mm,
                                         "source": self.source}}

    @classmethod
    def from_dict(cls, d: dict, *, path=None) -> ApolloMetricCamera:
        """Inverse of :meth:`to_dict`; InputError naming the key on a bad block."""
        io = d.get("interior_orientation")
        if not isinstance(io, dict):
            raise InputError(path, "missing key 'camera.interior_orientation' (apollo_metric)")
        dist = d.get("distortion") or {}
        try:
            distortion = ApolloMetricDistortion(
                tuple(float(v) for v in dist.get("pp_mm", (0.0, 0.0))),
                tuple(float(v) for v in dist.get("od_k", (0.0, 0.0, 0.0))),
                tuple(float(v) for v in dist.get("decenter", (0.0, 0.0, 0.0))))
            if len(distortion.pp_mm) != 2 or len(distortion.od_k) != 3 or \
                    len(distortion.decenter) != 3:
                raise ValueError("pp_mm needs 2 numbers, od_k and decenter 3")
        except (TypeError, ValueError) as exc:
            raise InputError(path, f"bad key 'camera.distortion': {exc}") from None
        try:
            cam = cls(int(d["width"]), int(d["height"]), io["px_to_mm"],
                      focal_length_mm=float(io.get("focal_length_mm", FOCAL_LENGTH_MM)),
                      distortion=distortion, source=io.get("source"))
        except KeyError as exc:
            raise InputError(path, f"missing key 'camera.{exc.args[0]}'") from None
        except (TypeError, ValueError) as exc:
            raise InputError(path, f"bad key 'camera.interior_orientation': {exc}") from None
        alpha = (cam.source or {}).get("alpha_cube") if isinstance(cam.source, dict) else None
        if alpha is not None:
            key = "camera.interior_orientation.source.alpha_cube"
            try:
                kwargs = _alpha_kwargs(alpha)
            except KeyError as exc:
                raise InputError(path, f"missing key '{key}.{exc.args[0]}'") from None
            except (TypeError, ValueError, OverflowError, AttributeError):
                raise InputError(path, f"bad key '{key}': AlphaSamples, AlphaLines, BetaSamples "
                                 "and BetaLines must be whole numbers, the starting and ending "
                                 "samples and lines numbers") from None
            if not all(np.isfinite(v) for v in kwargs.values()) or min(
                    kwargs[k] for k in ("alpha_samples", "alpha_lines", "beta_samples",
                                        "beta_lines")) < 1:
                raise InputError(path, f"bad key '{key}': sizes must be >= 1 and every value "
                                 "finite")
        for k in ("fx", "fy", "cx", "cy"):
            if k in d and not np.isclose(float(d[k]), getattr(cam, k), rtol=1e-9, atol=1e-6):
                raise InputError(path, f"key 'camera.{k}' = {d[k]} disagrees with the interior "
                                 f"orientation ({getattr(cam, k):.9g})")
        return cam

    def __repr__(self) -> str:
        return (f"ApolloMetricCamera({self.width}x{self.height}, fx={self.fx:.3f}, "
                f"fy={self.fy:.3f}, cx={self.cx:.3f}, cy={self.cy:.3f})")


def _alpha_kwargs(d: dict) -> dict[str, Any]:
    return {"alpha_samples": int(d["AlphaSamples"]), "alpha_lines": int(d["AlphaLines"]),
            "alpha_starting_sample": float(d["AlphaStartingSample"]),
            "alpha_starting_line": float(d["AlphaStartingLine"]),
            "alpha_ending_sample": float(d["AlphaEndingSample"]),
            "alpha_ending_line": float(d["AlphaEndingLine"]),
            "beta_samples": int(d["BetaSamples"]), "beta_lines": int(d["BetaLines"])}

