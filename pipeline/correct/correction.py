"""Geometric and photometric correction of a frame image (the science of stage ``correct``).

Array functions only: interior orientation from fiducial marks found in the image (an affine
fitted to their nominal positions, residuals reported), lens-distortion removal by resampling
onto an ideal pinhole grid, a validity mask (borders, fiducial/reseau marks, nodata,
saturation), photometric normalisation by a disk function evaluated at the incidence and
emission angles from the prior pose and the Sun, and contrast normalisation.

Pixel coordinates follow CONVENTIONS: (u, v) = (sample, line), the centre of pixel
[row 0, col 0] at (0.5, 0.5). Maps hold *raw* (u, v) for every *corrected* pixel, so the
corrected image is ``raw(map_u, map_v)`` and a point found in the corrected image goes back to
the raw image by interpolating the maps at it (:func:`corrected_to_raw`).

The default backend is OpenCV/NumPy; :mod:`pipeline.correct.correction_kornia` does the same
resampling and normalisation with kornia (batched, on a GPU when there is one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from pipeline.core.config import R_MOON_KM

__all__ = [
    "FiducialFit",
    "find_fiducials",
    "fit_fiducial_affine",
    "correction_maps",
    "mapping_grid",
    "grid_corrected_to_raw",
    "remap_image",
    "corrected_to_raw",
    "raw_to_corrected",
    "validity_mask",
    "disc_mask",
    "polygon_coverage",
    "polygon_centroid",
    "view_angles",
    "photometric_normalise",
    "contrast_normalise",
]


def _check_image(image, name: str = "image") -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W), got {arr.shape}")
    return arr


def _check_points(points, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
    return arr


# ---------------------------------------------------------------------------------------------
# Interior orientation: fiducial marks


def find_fiducials(image, polygons_px, *, search_px: float = 12.0,
                   dark_fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Find dark fiducial marks of known shape near their expected positions.

    Each mark is a dark polygon (e.g. the Apollo Metric camera's mid-side triangles). Its
    anti-aliased template is matched (sum of squared differences, OpenCV ``matchTemplate``)
    against the image's darkness map ``clip((background - I) / (background - black), 0, 1)``
    over shifts of up to ``search_px``; the best shift is refined to sub-pixel by a parabola
    through the neighbouring scores. The mark's position is its polygon centroid plus the
    shift, so a dark shadow touching a mark does not pull it (as it would a blob centroid).

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Raw image (any real dtype; NaN is treated as background).
    polygons_px : sequence of array_like, each shape (K, 2)
        Expected outline of each mark in raw (u, v) pixels (CONVENTIONS), K >= 3.
    search_px : float, optional
        Largest shift searched, px.
    dark_fraction : float, optional
        A mark is accepted when the mean darkness under the template is above this.

    Returns
    -------
    measured_px : ndarray, shape (N, 2)
        Measured (u, v) of each mark's centroid; NaN for marks not found.
    marks : ndarray, shape (H, W), bool
        The pixels of the marks found, at their measured positions (for masking).
    """
    img = _check_image(image).astype(np.float32)
    polys = [_check_points(p, "polygons_px[k]") for p in polygons_px]
    h, w = img.shape
    fin = np.isfinite(img)
    if not fin.any():
        return np.full((len(polys), 2), np.nan), np.zeros((h, w), bool)
    s = int(np.ceil(search_px))
    margin = 3
    measured = np.full((len(polys), 2), np.nan)
    marks = np.zeros((h, w), np.uint8)
    for k, poly in enumerate(polys):
        u0, v0 = np.floor(poly.min(0)).astype(int) - margin
        u1, v1 = np.ceil(poly.max(0)).astype(int) + margin
        tmpl = polygon_coverage(poly - [u0, v0], (v1 - v0, u1 - u0))
        # search window; pixels outside the image are unknown and left out of the fit (a
        # mark cut by the frame edge is matched on its visible part)
        r0, r1, c0, c1 = v0 - s, v1 + s, u0 - s, u1 + s
        win = np.full((r1 - r0, c1 - c0), np.nan, np.float32)
        rr0, rr1, cc0, cc1 = max(r0, 0), min(r1, h), max(c0, 0), min(c1, w)
        if rr1 <= rr0 or cc1 <= cc0:
            continue
        win[rr0 - r0:rr1 - r0, cc0 - c0:cc1 - c0] = img[rr0:rr1, cc0:cc1]
        known = np.isfinite(win)
        vals = win[known]
        black, background = np.percentile(vals, [0.5, 50.0])
        if background - black <= 0:
            continue
        dark = np.clip((background - np.nan_to_num(win, nan=background))
                       / (background - black), 0.0, 1.0).astype(np.float32)
        # both blurred a little: the squared-difference surface becomes smooth near its
        # minimum, so the parabola below finds the sub-pixel shift without bias
        dark = cv2.GaussianBlur(dark, (0, 0), 1.0)
        tmpl = cv2.GaussianBlur(tmpl, (0, 0), 1.0, borderType=cv2.BORDER_CONSTANT)
        # masked sum of squared differences over all shifts: sum k (D - T)^2 / sum k
        # (float64: OpenCV correlates large kernels by DFT, float32 would lose the minimum)
        kf = known.astype(np.float64)
        dark = dark.astype(np.float64)
        tmpl = tmpl.astype(np.float64)
        t2 = tmpl * tmpl
        num = (cv2.filter2D(dark * dark * kf, -1, np.ones_like(tmpl), anchor=(0, 0),
                            borderType=cv2.BORDER_CONSTANT)
               - 2 * cv2.filter2D(dark * kf, -1, tmpl, anchor=(0, 0),
                                  borderType=cv2.BORDER_CONSTANT)
               + cv2.filter2D(kf, -1, t2, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT))
        den = cv2.filter2D(kf, -1, np.ones_like(tmpl), anchor=(0, 0),
                           borderType=cv2.BORDER_CONSTANT)
        ns = (2 * s + 1, 2 * s + 1)
        score = (num[:ns[0], :ns[1]] / np.maximum(den[:ns[0], :ns[1]], 1.0)).astype(np.float64)
        cover_t = cv2.filter2D(kf, -1, tmpl, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        score[cover_t[:ns[0], :ns[1]] < 0.5 * tmpl.sum()] = np.inf
        j, i = np.unravel_index(np.argmin(score), score.shape)
        if not np.isfinite(score[j, i]):
            continue
        dx, dy = float(i), float(j)
        if 0 < i < score.shape[1] - 1 and np.isfinite(score[j, i - 1:i + 2]).all():
            a, b, c = score[j, i - 1], score[j, i], score[j, i + 1]
            den_ = a - 2 * b + c
            dx += 0.5 * (a - c) / den_ if den_ > 0 else 0.0
        if 0 < j < score.shape[0] - 1 and np.isfinite(score[j - 1:j + 2, i]).all():
            a, b, c = score[j - 1, i], score[j, i], score[j + 1, i]
            den_ = a - 2 * b + c
            dy += 0.5 * (a - c) / den_ if den_ > 0 else 0.0
        under = dark[j:j + tmpl.shape[0], i:i + tmpl.shape[1]]
        cover = float(np.sum(under * tmpl) / max(tmpl.sum(), 1e-6))
        if cover < dark_fraction:
            continue
        shift = np.array([dx - s, dy - s])
        measured[k] = polygon_centroid(poly) + shift
        moved = np.round((poly + shift - 0.5) * 16).astype(np.int32)
        cv2.fillPoly(marks, [moved], 1, shift=4)
    return measured, marks.astype(bool)


def polygon_coverage(poly_px, shape, *, supersample: int = 8) -> np.ndarray:
    """Fraction of each pixel a polygon covers (supersampled rasterisation).

    Parameters
    ----------
    poly_px : array_like, shape (K, 2)
        Vertices in CONVENTIONS (u, v) of this raster.
    shape : tuple of int
        (H, W).
    supersample : int, optional
        Sub-pixels per pixel along each axis (accuracy about 1 / supersample px).

    Returns
    -------
    ndarray, shape (H, W), float32
        Coverage 0..1.
    """
    p = _check_points(poly_px, "poly_px")
    h, w = int(shape[0]), int(shape[1])
    ss = int(supersample)
    hi = np.zeros((h * ss, w * ss), np.uint8)
    pts = np.round(p * ss - 0.5).astype(np.int32)
    cv2.fillPoly(hi, [pts], 1)
    return hi.reshape(h, ss, w, ss).mean(axis=(1, 3)).astype(np.float32)


def polygon_centroid(poly) -> np.ndarray:
    """Centroid of the area of a simple polygon (the vertex mean when it has no area).

    Parameters
    ----------
    poly : array_like, shape (N, 2)
        Vertices in order (either sense), any unit.

    Returns
    -------
    ndarray, shape (2,)
        The centroid, in the vertices' unit.
    """
    poly = np.asarray(poly, float)
    x, y = poly[:, 0], poly[:, 1]
    xs, ys = np.roll(x, -1), np.roll(y, -1)
    cross = x * ys - xs * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-12:
        return poly.mean(0)
    return np.array([np.sum((x + xs) * cross), np.sum((y + ys) * cross)]) / (6.0 * area)


@dataclass
class FiducialFit:
    """An affine interior orientation fitted to fiducial marks.

    ``raw_from_nominal`` maps nominal-frame pixels (the ideal scan grid) to raw pixels:
    ``raw = A[:, :2] @ nominal + A[:, 2]``. A failed fit is falsy.

    Attributes
    ----------
    raw_from_nominal : ndarray, shape (2, 3)
    residuals_px : ndarray, shape (N, 2)
        Measured minus fitted raw position per mark (NaN for marks not found).
    rms_px : float
        Root-mean-square residual length over the marks used (NaN when no redundancy).
    n_used : int
    success : bool
    message : str
    """

    raw_from_nominal: np.ndarray
    residuals_px: np.ndarray
    rms_px: float
    n_used: int
    success: bool
    message: str = ""
    extra: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return self.success

    def to_dict(self) -> dict:
        """JSON-able summary."""
        return {"raw_from_nominal": self.raw_from_nominal.tolist(),
                "residuals_px": np.where(np.isfinite(self.residuals_px), self.residuals_px,
                                         None).tolist(),
                "rms_px": None if not np.isfinite(self.rms_px) else float(self.rms_px),
                "n_used": self.n_used, "success": self.success, "message": self.message}


def fit_fiducial_affine(measured_px, nominal_px, *, min_marks: int = 3) -> FiducialFit:
    """Least-squares affine from nominal mark positions to measured raw positions.

    Parameters
    ----------
    measured_px : array_like, shape (N, 2)
        Measured (u, v) of the marks in the raw image (NaN where not found).
    nominal_px : array_like, shape (N, 2)
        Their nominal (u, v) on the ideal scan grid.
    min_marks : int, optional
        Fewest marks for a fit (3 determine an affine exactly; 4 give 2 redundant values).

    Returns
    -------
    FiducialFit
        Falsy (identity transform) when fewer than ``min_marks`` marks were found.
    """
    meas = _check_points(measured_px, "measured_px")
    nom = _check_points(nominal_px, "nominal_px")
    if meas.shape != nom.shape:
        raise ValueError(f"measured_px {meas.shape} and nominal_px {nom.shape} differ")
    ok = np.all(np.isfinite(meas), axis=1)
    n = int(ok.sum())
    ident = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    if n < max(min_marks, 3):
        return FiducialFit(ident, np.full_like(meas, np.nan), float("nan"), n, False,
                           f"{n} fiducial mark(s) found, {max(min_marks, 3)} needed")
    design = np.c_[nom[ok], np.ones(n)]
    sol, *_ = np.linalg.lstsq(design, meas[ok], rcond=None)
    a = sol.T
    fitted = nom @ a[:, :2].T + a[:, 2]
    res = np.where(ok[:, None], meas - fitted, np.nan)
    dof = 2 * n - 6
    rms = float(np.sqrt(np.nansum(res**2) / n)) if dof > 0 else float("nan")
    return FiducialFit(a, res, rms, n, True, f"affine from {n} marks")


# ---------------------------------------------------------------------------------------------
# Geometric resampling


def correction_maps(shape, *, fx: float, fy: float, cx: float, cy: float,
                    project: Callable[[np.ndarray], np.ndarray] | None = None,
                    raw_from_nominal=None) -> tuple[np.ndarray, np.ndarray]:
    """Raw-image (u, v) of every pixel of the corrected (ideal pinhole) image.

    The corrected image is a distortion-free pinhole image with intrinsics (fx, fy, cx, cy).
    The ray of each corrected pixel is projected by the real camera model (its distortion
    included) onto the nominal pixel grid and taken to the raw image by the fiducial affine.

    Parameters
    ----------
    shape : tuple of int
        (H, W) of the corrected image.
    fx, fy, cx, cy : float
        Pinhole intrinsics of the corrected image, px (cx, cy in CONVENTIONS coordinates).
    project : callable, optional
        ``project(X_cam (N, 3)) -> uv (N, 2)``: the camera model (e.g.
        ``FrameCamera.project``, ``ApolloMetricCamera.project``). None: the ideal pinhole
        itself (no distortion).
    raw_from_nominal : array_like, shape (2, 3), optional
        Fiducial affine (:class:`FiducialFit`); None: identity.

    Returns
    -------
    map_u, map_v : ndarray, shape (H, W), float32
        Raw (u, v) per corrected pixel.
    """
    h, w = int(shape[0]), int(shape[1])
    uu, vv = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.c_[(uu.ravel() - cx) / fx, (vv.ravel() - cy) / fy, np.ones(h * w)]
    if project is not None:
        nom = np.asarray(project(rays), dtype=np.float64)
        if nom.shape != (h * w, 2):
            raise ValueError(f"project returned shape {nom.shape}, expected {(h * w, 2)}")
    else:
        nom = np.c_[uu.ravel(), vv.ravel()]
    if raw_from_nominal is not None:
        a = np.asarray(raw_from_nominal, dtype=np.float64)
        if a.shape != (2, 3):
            raise ValueError(f"raw_from_nominal must have shape (2, 3), got {a.shape}")
        nom = nom @ a[:, :2].T + a[:, 2]
    return (nom[:, 0].reshape(h, w).astype(np.float32),
            nom[:, 1].reshape(h, w).astype(np.float32))


def mapping_grid(map_u, map_v, *, step_px: int = 8) -> dict[str, np.ndarray]:
    """A compact form of the maps: their values on a grid every ``step_px`` corrected px.

    Parameters
    ----------
    map_u, map_v : ndarray, shape (H, W)
    step_px : int, optional

    Returns
    -------
    dict
        ``grid_u (n,)``, ``grid_v (m,)`` (corrected (u, v) of the nodes, last node at the
        last pixel centre) and ``raw_u, raw_v (m, n)``; see :func:`grid_corrected_to_raw`.
    """
    mu, mv = np.asarray(map_u), np.asarray(map_v)
    h, w = mu.shape
    cols = np.unique(np.r_[np.arange(0, w, step_px), w - 1])
    rows = np.unique(np.r_[np.arange(0, h, step_px), h - 1])
    return {"grid_u": cols + 0.5, "grid_v": rows + 0.5,
            "raw_u": mu[np.ix_(rows, cols)].astype(np.float64),
            "raw_v": mv[np.ix_(rows, cols)].astype(np.float64)}


def grid_corrected_to_raw(uv, grid: dict) -> np.ndarray:
    """Corrected (u, v) to raw (u, v) through a :func:`mapping_grid` (bilinear, extrapolated).

    Parameters
    ----------
    uv : array_like, shape (N, 2)
    grid : dict
        From :func:`mapping_grid` (or ``mapping.npz`` of stage ``correct``).

    Returns
    -------
    ndarray, shape (N, 2)
    """
    from scipy.interpolate import RegularGridInterpolator

    pts = _check_points(uv, "uv")
    axes = (np.asarray(grid["grid_v"]), np.asarray(grid["grid_u"]))
    out = np.empty_like(pts)
    for k, key in enumerate(("raw_u", "raw_v")):
        f = RegularGridInterpolator(axes, np.asarray(grid[key]), method="linear",
                                    bounds_error=False, fill_value=None)
        out[:, k] = f(pts[:, ::-1]) if len(pts) else np.zeros(0)
    return out


def remap_image(image, map_u, map_v, *, interpolation: str = "linear") -> np.ndarray:
    """Resample ``image`` at raw (u, v) positions (OpenCV); NaN outside the image.

    Parameters
    ----------
    image : ndarray, shape (H0, W0)
    map_u, map_v : ndarray, shape (H, W)
        Raw (u, v), CONVENTIONS pixel coordinates.
    interpolation : {"linear", "cubic", "nearest"}

    Returns
    -------
    ndarray, shape (H, W), float32
    """
    img = _check_image(image).astype(np.float32)
    mu, mv = np.asarray(map_u, np.float32), np.asarray(map_v, np.float32)
    if mu.shape != mv.shape or mu.ndim != 2:
        raise ValueError(f"map_u {mu.shape} and map_v {mv.shape} must be equal (H, W)")
    flag = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC,
            "nearest": cv2.INTER_NEAREST}[interpolation]
    return cv2.remap(img, mu - 0.5, mv - 0.5, flag, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=float("nan"))


def corrected_to_raw(uv, map_u, map_v) -> np.ndarray:
    """Take corrected-image (u, v) points to raw-image (u, v) through the maps (bilinear).

    Parameters
    ----------
    uv : array_like, shape (N, 2)
    map_u, map_v : ndarray, shape (H, W)

    Returns
    -------
    ndarray, shape (N, 2)
    """
    pts = _check_points(uv, "uv")
    if len(pts) == 0:
        return pts.copy()
    out = np.empty_like(pts)
    for k, m in enumerate((map_u, map_v)):
        out[:, k] = cv2.remap(np.asarray(m, np.float32),
                              (pts[:, 0] - 0.5).astype(np.float32)[None],
                              (pts[:, 1] - 0.5).astype(np.float32)[None],
                              cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]
    # the maps are smooth: extrapolate linearly outside the grid instead of clamping
    h, w = np.shape(map_u)
    outside = (pts[:, 0] < 0.5) | (pts[:, 1] < 0.5) | (pts[:, 0] > w - 0.5) | (pts[:, 1] > h - 0.5)
    if outside.any():
        out[outside] = _affine_extrapolate(pts[outside], map_u, map_v)
    return out


def _affine_extrapolate(pts, map_u, map_v) -> np.ndarray:
    h, w = np.shape(map_u)
    step = max(1, min(h, w) // 16)
    vv, uu = np.mgrid[0:h:step, 0:w:step]
    src = np.c_[uu.ravel() + 0.5, vv.ravel() + 0.5, np.ones(uu.size)]
    dst = np.c_[np.asarray(map_u)[vv, uu].ravel(), np.asarray(map_v)[vv, uu].ravel()]
    sol, *_ = np.linalg.lstsq(src, dst, rcond=None)
    return np.c_[pts, np.ones(len(pts))] @ sol


def raw_to_corrected(uv_raw, map_u, map_v, *, iterations: int = 10) -> np.ndarray:
    """Invert the maps: raw (u, v) to corrected (u, v), by fixed-point iteration.

    Parameters
    ----------
    uv_raw : array_like, shape (N, 2)
    map_u, map_v : ndarray, shape (H, W)
    iterations : int, optional

    Returns
    -------
    ndarray, shape (N, 2)
    """
    target = _check_points(uv_raw, "uv_raw")
    est = target.copy()
    for _ in range(iterations):
        est = est + (target - corrected_to_raw(est, map_u, map_v))
    return est


# ---------------------------------------------------------------------------------------------
# Masks


def disc_mask(shape, centres_px, radius_px: float) -> np.ndarray:
    """Boolean mask, True inside discs of ``radius_px`` around (u, v) centres.

    Parameters
    ----------
    shape : tuple of int
        (H, W).
    centres_px : array_like, shape (N, 2)
    radius_px : float

    Returns
    -------
    ndarray, shape (H, W), bool
    """
    pts = _check_points(centres_px, "centres_px")
    m = np.zeros((int(shape[0]), int(shape[1])), np.uint8)
    for u, v in pts[np.all(np.isfinite(pts), axis=1)]:
        cv2.circle(m, (int(round(u * 16 - 8)), int(round(v * 16 - 8))),
                   int(round(radius_px * 16)), 1, -1, shift=4)
    return m.astype(bool)


def validity_mask(raw, map_u, map_v, *, raw_invalid=None, border_px: float = 4.0,
                  saturation: float | None = None, dilate_px: int = 2) -> np.ndarray:
    """Validity mask of the corrected image.

    A corrected pixel is valid when it maps inside the raw image at least ``border_px`` from
    its edge, onto finite raw data that is not saturated and not in ``raw_invalid`` (fiducial
    and reseau marks), all grown by ``dilate_px``.

    Parameters
    ----------
    raw : ndarray, shape (H0, W0)
        Raw image.
    map_u, map_v : ndarray, shape (H, W)
    raw_invalid : ndarray, shape (H0, W0), bool, optional
        Raw pixels to exclude (marks).
    border_px : float, optional
    saturation : float, optional
        Raw values >= this are invalid (e.g. 255 for 8-bit).
    dilate_px : int, optional

    Returns
    -------
    ndarray, shape (H, W), bool
    """
    img = _check_image(raw)
    h0, w0 = img.shape
    bad = ~np.isfinite(img)
    if saturation is not None:
        bad |= np.nan_to_num(img, nan=0.0) >= saturation
    if raw_invalid is not None:
        ri = np.asarray(raw_invalid, bool)
        if ri.shape != img.shape:
            raise ValueError(f"raw_invalid {ri.shape} must match raw {img.shape}")
        bad |= ri
    if dilate_px > 0 and bad.any():
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
        bad = cv2.dilate(bad.astype(np.uint8), k).astype(bool)
    mu, mv = np.asarray(map_u), np.asarray(map_v)
    inside = ((mu >= border_px) & (mv >= border_px) & (mu <= w0 - border_px)
              & (mv <= h0 - border_px))
    badc = remap_image(bad.astype(np.float32), mu, mv, interpolation="linear")
    return inside & (np.nan_to_num(badc, nan=1.0) < 0.01)


# ---------------------------------------------------------------------------------------------
# Photometry


def view_angles(shape, *, fx: float, fy: float, cx: float, cy: float, rotation, center_km,
                sun_direction, radius_km: float = R_MOON_KM,
                step_px: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Incidence, emission and phase angle per pixel of an ideal pinhole image, on a sphere.

    Rays are intersected with the sphere on a grid every ``step_px`` pixels and the angles are
    interpolated bilinearly (they vary slowly); rays that miss the sphere give NaN.

    Parameters
    ----------
    shape : tuple of int
        (H, W).
    fx, fy, cx, cy : float
        Pinhole intrinsics, px.
    rotation : array_like, shape (3, 3)
        ``cam_from_world`` rotation (ME frame).
    center_km : array_like, shape (3,)
        Camera centre in ME, km.
    sun_direction : array_like, shape (3,)
        Unit vector from the Moon's centre to the Sun (ME). The Sun is far: the same
        direction at every ground point.
    radius_km : float, optional
        Radius of the sphere, km (``body.radius_km``).
    step_px : int, optional
        Spacing of the grid of intersected rays, px.

    Returns
    -------
    incidence_deg, emission_deg, phase_deg : ndarray, shape (H, W), float32
    """
    h, w = int(shape[0]), int(shape[1])
    rot = np.asarray(rotation, float).reshape(3, 3)
    c = np.asarray(center_km, float).reshape(3)
    s = np.asarray(sun_direction, float).reshape(3)
    s = s / np.linalg.norm(s)
    gu = np.linspace(0.5, w - 0.5, max(2, int(np.ceil(w / step_px)) + 1))
    gv = np.linspace(0.5, h - 0.5, max(2, int(np.ceil(h / step_px)) + 1))
    uu, vv = np.meshgrid(gu, gv)
    d_cam = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], -1)
    d = d_cam @ rot  # = (R^T d_cam^T)^T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    b = d @ c
    disc = b**2 - (c @ c - radius_km**2)
    t = -b - np.sqrt(np.where(disc >= 0, disc, np.nan))
    x = c + t[..., None] * d
    n = x / radius_km
    cos_i = n @ s
    to_cam = -d
    cos_e = np.sum(n * to_cam, -1)
    cos_g = to_cam @ s
    ang = [np.degrees(np.arccos(np.clip(a, -1, 1))).astype(np.float32)
           for a in (cos_i, cos_e, cos_g)]
    return tuple(cv2.resize(a, (w, h), interpolation=cv2.INTER_LINEAR) for a in ang)


def photometric_normalise(image, incidence_deg, emission_deg, phase_deg, *,
                          model: str = "lunar_lambert", params: dict | None = None,
                          reference=(30.0, 0.0, 30.0), min_cos: float = 0.05) -> np.ndarray:
    """Divide out the photometric function: the image as if seen at a reference geometry.

    ``out = image * F(i_ref, e_ref, g_ref) / F(i, e, g)`` with ``F`` the model's reflectance
    (:func:`pipeline.correct.photometry.normalization_factor`: lunar-Lambert, Lommel-Seeliger,
    Hapke with ``params``).
    Pixels with cos(i) or cos(e) below ``min_cos`` (terminator, limb) become NaN.

    Parameters
    ----------
    image : ndarray, shape (H, W)
    incidence_deg, emission_deg, phase_deg : ndarray, shape (H, W)
    model : {"lunar_lambert", "lommel_seeliger", "hapke", "none"}
    params : dict, optional
        Hapke parameters (fields of :class:`pipeline.correct.photometry.HapkeParams`); None: the
        module's defaults.
    reference : tuple of float, optional
        (i, e, g) reference angles, degrees.
    min_cos : float, optional

    Returns
    -------
    ndarray, shape (H, W), float32
    """
    img = _check_image(image).astype(np.float32)
    arrs = [np.asarray(a, np.float64) for a in (incidence_deg, emission_deg, phase_deg)]
    for name, a in zip(("incidence_deg", "emission_deg", "phase_deg"), arrs, strict=True):
        if a.shape != img.shape:
            raise ValueError(f"{name} {a.shape} must match image {img.shape}")
    if model == "none":
        return img.copy()
    from pipeline.correct import photometry

    i, e, g = arrs
    cos_i, cos_e = np.cos(np.radians(i)), np.cos(np.radians(e))
    hp = None
    if model == "hapke" and params:
        hp = photometry.HapkeParams(**params)
    factor = photometry.normalization_factor(
        cos_i, cos_e, g, model=model, ref_incidence_deg=float(reference[0]),
        ref_emission_deg=float(reference[1]), ref_phase_deg=float(reference[2]),
        hapke_params=hp)
    ok = (cos_i > min_cos) & (cos_e > min_cos) & np.isfinite(factor)
    out = np.where(ok, img * np.where(ok, factor, 0.0), np.nan)
    return out.astype(np.float32)


def contrast_normalise(image, mask=None, *, method: str = "local", sigma_px: float = 32.0,
                       clip_limit: float = 2.0, tile_px: int = 128,
                       eps: float = 1e-6) -> np.ndarray:
    """Contrast normalisation of a (corrected) image over its valid pixels.

    Parameters
    ----------
    image : ndarray, shape (H, W)
    mask : ndarray, shape (H, W), bool, optional
        Valid pixels; others (and NaN) are ignored and set to 0 on output.
    method : {"local", "clahe", "global", "none"}
        ``local``: subtract a Gaussian local mean and divide by the local standard deviation
        (normalised convolution over the mask, scale ``sigma_px``); ``clahe``: OpenCV CLAHE on
        the 1st..99th percentile range (tiles of ``tile_px``), then standardised; ``global``:
        zero mean, unit standard deviation; ``none``: unchanged (invalid set to 0).
    sigma_px : float, optional
    clip_limit : float, optional
        CLAHE clip limit.
    tile_px : int, optional
    eps : float, optional

    Returns
    -------
    ndarray, shape (H, W), float32
        Zero mean, unit variance (locally for ``local``); 0 where invalid.
    """
    img = _check_image(image).astype(np.float32)
    valid = np.isfinite(img)
    if mask is not None:
        m = np.asarray(mask, bool)
        if m.shape != img.shape:
            raise ValueError(f"mask {m.shape} must match image {img.shape}")
        valid &= m
    x = np.where(valid, img, 0.0).astype(np.float32)
    if method == "none":
        return x
    if not valid.any():
        return np.zeros_like(x)
    if method == "global":
        mu, sd = x[valid].mean(), x[valid].std()
        return np.where(valid, (x - mu) / (sd + eps), 0.0).astype(np.float32)
    if method == "clahe":
        lo, hi = np.percentile(x[valid], [1.0, 99.0])
        u8 = np.clip((x - lo) / max(hi - lo, eps) * 255.0, 0, 255).astype(np.uint8)
        h, w = img.shape
        tiles = (max(1, w // tile_px), max(1, h // tile_px))
        y = cv2.createCLAHE(clipLimit=clip_limit, tileGridSize=tiles).apply(u8).astype(np.float32)
        mu, sd = y[valid].mean(), y[valid].std()
        return np.where(valid, (y - mu) / (sd + eps), 0.0).astype(np.float32)
    if method != "local":
        raise ValueError(f"unknown contrast method {method!r}")
    wv = valid.astype(np.float32)
    blur = lambda a: cv2.GaussianBlur(a, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT_101)  # noqa: E731
    sw = blur(wv)
    mean = blur(x) / np.maximum(sw, eps)
    var = blur(x * x) / np.maximum(sw, eps) - mean**2
    sd = np.sqrt(np.maximum(var, 0.0))
    floor = max(float(np.median(sd[valid])) * 0.05, eps)
    return np.where(valid, (x - mean) / np.maximum(sd, floor), 0.0).astype(np.float32)
