"""Crater detection under a known Sun (the science of stage ``detect``).

A fresh lunar crater lit from a known direction shows a dark crescent (the shadowed inner wall
on the Sun's side), a bright crescent (the lit inner wall opposite) and a roughly circular rim.
The detector uses exactly that, in two steps:

1. **Candidates**: normalised cross-correlation (OpenCV ``matchTemplate``) with templates of a
   shaded bowl-shaped crater (parabolic bowl, raised rim, Lambert shading with cast shadows)
   rendered for the Sun's azimuth and elevation in the image, at radii spaced by 2^(1/4) on a
   pyramid (``cv2.resize`` area averaging, so level ``L`` has pixels of ``2**L`` raw px and the
   template stays 3..8 px in radius). Local maxima above a size-dependent threshold; duplicates
   across scales suppressed (greedy non-maximum suppression by score). A second, independent
   source: Sun-signed gradient voting (:mod:`pipeline.detect.crater_candidates`) on the same levels.
2. **Rim fit**: along rays from the candidate centre, the rim crest is where the brightness
   derivative along the ray has the sign the Sun predicts (dark->bright going outwards on the
   Sun's side, bright->dark on the far side). The strongest such edge per ray, to sub-pixel,
   gives rim points; a robust circle (then, with enough coverage, an ellipse) fitted to them
   gives the centre, axes and angle. The confidence is a logistic model
   (:func:`rim_confidence`) of the template correlation, the share of rays that agree with the
   fitted rim, the vote score and the rim's contrast.

Conventions: pixel (u, v) per CONVENTIONS (centre of pixel [0, 0] at (0.5, 0.5)). The Sun's
direction in the image is ``sun_azimuth_deg``: the angle of the image-plane vector pointing
*towards* the Sun, ``atan2(dv, du)`` in degrees (0 = Sun towards +u, 90 = towards +v).
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np

from pipeline.geometry.camera import sun_direction_in_image
from pipeline.io.stagefiles import CRATER_COLUMNS

__all__ = ["Craters", "DetectOptions", "detect_craters", "standardise", "crater_template",
           "sun_direction_in_image", "estimate_sun_azimuth",
           "match_craters", "nadir_homography", "warp_homography", "apply_homography",
           "rim_confidence", "confidence_features", "CONFIDENCE_WEIGHTS", "CONFIDENCE_FEATURES"]

_MIN_TEXTURE = 0.02  # lowest median gradient (MAD per px, level 0) of an image with texture
_RIM_LEVEL_RMAX = 24.0  # the rim fit runs on the pyramid level that keeps r below this (px)
_EDGE_FACTOR_MIN = 1.3  # edge peak / ray mean of a rim edge on the shortest rays
_PRUNE = 0.4  # fewest share of rays with a Sun-consistent edge after the first rim fit



@dataclass
class Craters:
    """Detected craters, one row per crater (arrays of equal length N).

    Attributes
    ----------
    u_px, v_px : ndarray, shape (N,)
        Centre, CONVENTIONS pixel coordinates.
    a_px, b_px : ndarray, shape (N,)
        Semi-major and semi-minor axes of the rim ellipse, px.
    angle_deg : ndarray, shape (N,)
        Angle of the major axis from +u towards +v, degrees in [0, 180).
    diameter_px : ndarray, shape (N,)
        Rim diameter ``a_px + b_px``, px.
    diameter_km : ndarray, shape (N,)
        ``diameter_px * gsd_km`` (NaN when the GSD is unknown).
    confidence : ndarray, shape (N,)
        0..1.
    warnings : list of str
        Why the list is empty or short (bad input), for the stage to report.
    """

    u_px: np.ndarray
    v_px: np.ndarray
    a_px: np.ndarray
    b_px: np.ndarray
    angle_deg: np.ndarray
    diameter_px: np.ndarray
    diameter_km: np.ndarray
    confidence: np.ndarray
    warnings: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.u_px)

    @classmethod
    def empty(cls, warning: str | None = None) -> Craters:
        """No craters, with a warning."""
        z = np.zeros(0)
        return cls(*(z.copy() for _ in CRATER_COLUMNS), warnings=[warning] if warning else [])

    def columns(self) -> dict[str, np.ndarray]:
        """The CSV columns in order."""
        return {c: getattr(self, c) for c in CRATER_COLUMNS}

    def take(self, index) -> Craters:
        """A subset of the rows."""
        return Craters(*(getattr(self, c)[index] for c in CRATER_COLUMNS),
                       warnings=list(self.warnings),
                       extra={k: v[index] for k, v in self.extra.items()})


@dataclass(frozen=True)
class DetectOptions:
    """Options of :func:`detect_craters` (the stage's configuration builds them).

    Attributes
    ----------
    min_diameter_px : float
        Smallest rim diameter, px.
    max_diameter_px : float or None
        Largest rim diameter, px (at most 0.95 times the image's smaller side); None:
        ``max_diameter_fraction`` times the image's smaller side.
    max_diameter_fraction : float
    scales_per_octave : int
        Template radii per factor 2.
    ncc_threshold : float
        Lowest correlation of a candidate; the threshold used is
        ``max(ncc_threshold, ncc_sigma / sqrt(template pixels))`` (noise rejection for the
        smallest templates).
    ncc_sigma : float
    min_confidence : float
        Lowest confidence of a reported crater (0..1; :func:`rim_confidence`).
    max_candidates : int
        Candidates kept for the rim fit, best first.
    fit_ellipse : bool
        Fit an ellipse to the rim points when they cover the rim well (else a circle).
    n_rays : int
        Rays of the rim fit.
    template_depth_ratios : tuple of float
        Depth/diameter of the template craters; several give one correlation each per scale
        (the best is kept), e.g. (0.2, 0.08) for fresh and degraded craters.
    shallow_depth_ratios : tuple of float
        Further templates of degraded craters (depth/diameter, with a rim of a fifth of the
        depth), correlated only for craters of at least ``shallow_min_diameter_px`` (on the
        coarser pyramid levels, where they cost little).
    shallow_min_diameter_px : float
    min_valid_fraction : float
        Candidates whose bounding square of the rim holds fewer valid pixels (inside the
        image and the mask) than this fraction are dropped; 0.6 keeps craters cut by the
        image edge up to about their centre.
    amplitude_ref : float
        Reference of the pattern amplitude (correlation x window contrast / the median window
        contrast at that scale): the confidence model sees ``amplitude / amplitude_ref``.
    vote_min_diameter_px : float
        Smallest diameter, px, for which Sun-signed gradient voting
        (:mod:`pipeline.detect.crater_candidates`) adds candidates.
    vote_threshold : float
        Lowest vote score of a vote candidate (``inf``: no vote candidates).
    confidence_weights : tuple of float or None
        Weights of the confidence model (None: :data:`CONFIDENCE_WEIGHTS`).
    """

    min_diameter_px: float = 6.0
    max_diameter_px: float | None = None
    max_diameter_fraction: float = 0.8
    scales_per_octave: int = 4
    ncc_threshold: float = 0.3
    ncc_sigma: float = 6.0
    min_confidence: float = 0.5
    max_candidates: int = 4000
    fit_ellipse: bool = True
    n_rays: int = 48
    template_depth_ratios: tuple[float, ...] = (0.2,)
    shallow_depth_ratios: tuple[float, ...] = (0.05,)
    shallow_min_diameter_px: float = 16.0
    min_valid_fraction: float = 0.6
    amplitude_ref: float = 0.8
    vote_min_diameter_px: float = 16.0
    vote_threshold: float = 0.5
    confidence_weights: tuple[float, ...] | None = None


# ---------------------------------------------------------------------------------------------
# Templates (the Sun's direction in the image: pipeline.geometry.camera.sun_direction_in_image)


def crater_template(radius_px: float, *, sun_azimuth_deg: float, sun_elevation_deg: float,
                    size_factor: float = 1.6, depth_ratio: float = 0.2,
                    rim_ratio: float = 0.04, oversample: int = 4) -> np.ndarray:
    """Image of a shaded simple crater: parabolic bowl, raised rim, Lambert shading, shadows.

    Parameters
    ----------
    radius_px : float
        Rim radius, px.
    sun_azimuth_deg, sun_elevation_deg : float
        The Sun's direction in the image (see the module notes) and elevation, degrees.
    size_factor : float, optional
        Half-size of the template in units of the radius.
    depth_ratio, rim_ratio : float, optional
        Depth of the bowl below the rim and rim height above the plain, in diameters.
    oversample : int, optional
        Supersampling per pixel.

    Returns
    -------
    ndarray, shape (2k+1, 2k+1), float32
        Brightness (0..1) with the crater centre at the centre of pixel [k, k].
    """
    if radius_px <= 0:
        raise ValueError(f"radius_px must be positive, got {radius_px}")
    k = int(math.ceil(size_factor * radius_px))
    n = (2 * k + 1) * oversample
    step = 1.0 / oversample
    coords = (np.arange(n) + 0.5) * step - (k + 0.5)
    xx, yy = np.meshgrid(coords, coords)
    rho = np.hypot(xx, yy) / radius_px
    d = 2.0 * radius_px
    depth, rim = depth_ratio * d, rim_ratio * d
    inside = rho < 1.0
    h = np.where(inside, rim - (depth + rim) * (1.0 - rho**2), rim * np.maximum(rho, 1.0) ** -3)
    gy, gx = np.gradient(h, step)
    az, el = math.radians(sun_azimuth_deg), math.radians(max(sun_elevation_deg, 0.5))
    sun = np.array([math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)])
    # the image's v axis points down; heights point out of the image plane ("up")
    nrm = np.stack([-gx, -gy, np.ones_like(h)], -1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    shade = np.clip(nrm @ sun, 0.0, None)
    # cast shadows: march towards the Sun, a point is shadowed if the terrain rises above the ray
    lit = np.ones_like(h, bool)
    tan_el = math.tan(el)
    max_dist = 2.5 * radius_px
    for t in np.arange(step, max_dist, step):
        xs = xx + t * math.cos(az)
        ys = yy + t * math.sin(az)
        ix = np.clip(np.round((xs + k + 0.5) / step - 0.5).astype(int), 0, n - 1)
        iy = np.clip(np.round((ys + k + 0.5) / step - 0.5).astype(int), 0, n - 1)
        lit &= h[iy, ix] <= h + t * tan_el
    img = shade * lit
    img = img.reshape(2 * k + 1, oversample, 2 * k + 1, oversample).mean(axis=(1, 3))
    return img.astype(np.float32)


@functools.lru_cache(maxsize=256)
def _cached_template(radius_px, sun_azimuth_deg, sun_elevation_deg, depth_ratio=0.2,
                     rim_ratio=0.04):
    t = crater_template(radius_px, sun_azimuth_deg=sun_azimuth_deg,
                        sun_elevation_deg=sun_elevation_deg, depth_ratio=depth_ratio,
                        rim_ratio=rim_ratio, oversample=2)
    t.setflags(write=False)
    return t


# ---------------------------------------------------------------------------------------------
# Detection


def standardise(image, mask=None) -> tuple[np.ndarray | None, np.ndarray, str]:
    """The image as robust z-scores, the detector's input: ``(I - median) / (1.4826 MAD)``
    over the valid pixels, clipped to +-8, 0 elsewhere (the standard deviation where the MAD
    is 0).

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Brightness, any units (NaN = invalid).
    mask : ndarray, shape (H, W), bool, optional
        Valid pixels (besides the finite ones).

    Returns
    -------
    std : ndarray (H, W) float32, or None
        None when fewer than 16 pixels are valid or the image has no contrast.
    valid : ndarray (H, W) bool
    why : str
        Why ``std`` is None ("" otherwise).
    """
    img = np.asarray(image, np.float32)
    valid = np.isfinite(img)
    if mask is not None:
        valid &= np.asarray(mask, bool)
    if valid.sum() < 16:
        return None, valid, "no valid pixels"
    vals = img[valid]
    med = float(np.median(vals))
    mad = float(np.median(np.abs(vals - med))) * 1.4826
    if not np.isfinite(mad) or mad <= 1e-6 * max(1.0, abs(med)):
        sd = float(vals.std())
        if sd <= 1e-6 * max(1.0, abs(med)):
            return None, valid, "image is blank (no contrast)"
        mad = sd
    out = np.where(valid, (img - med) / mad, 0.0).astype(np.float32)
    return np.clip(out, -8.0, 8.0), valid, ""


def _radii(min_diameter_px, max_diameter_px, per_octave):
    r0, r1 = min_diameter_px / 2.0, max_diameter_px / 2.0
    n = max(1, int(math.floor(per_octave * math.log2(r1 / r0) + 1e-9)) + 1)
    return r0 * 2.0 ** (np.arange(n) / per_octave)


def _level_for(radius_px, level_radius_max):
    lev = 0
    while radius_px / 2.0**lev >= level_radius_max:
        lev += 1
    return lev


def _subpixel_peaks(score, js, is_):
    """Parabolic sub-pixel offsets (dx, dy) of peaks at rows ``js``, columns ``is_``."""
    h, w = score.shape
    ic = np.clip(is_, 1, w - 2)
    jc = np.clip(js, 1, h - 2)

    def para(a, b, c):
        den = a - 2.0 * b + c
        return np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)

    b = score[jc, ic]
    dx = para(score[jc, ic - 1], b, score[jc, ic + 1])
    dy = para(score[jc - 1, ic], b, score[jc + 1, ic])
    dx = np.where((is_ > 0) & (is_ < w - 1), np.clip(dx, -0.5, 0.5), 0.0)
    dy = np.where((js > 0) & (js < h - 1), np.clip(dy, -0.5, 0.5), 0.0)
    return dx, dy


def _correlate(std, tmpl) -> np.ndarray:
    """Normalised correlation of a template with a standardised image, same shape as it.

    The image is padded by the template's half size with its median (0 when standardised),
    so that craters cut by the edge score too; ``score[j, i]`` is the template centred on
    pixel ``[j, i]``. Flat windows (NaN or infinite correlation) score 0.
    """
    k = tmpl.shape[0] // 2
    padded = cv2.copyMakeBorder(std, k, k, k, k, cv2.BORDER_CONSTANT, value=0.0)
    sc = cv2.matchTemplate(padded, tmpl, cv2.TM_CCOEFF_NORMED)
    return np.nan_to_num(sc, nan=0.0, posinf=0.0, neginf=0.0)


def shading_axis(image, mask=None) -> tuple[float, float]:
    """The axis of the brightness gradients of a frame: the Sun's azimuth up to 180 deg.

    Under an oblique Sun the shading of the relief changes most along the Sun's direction,
    so the gradients of the whole frame line up with it. Their structure tensor, summed over
    the valid pixels (3 x 3 Sobel; pixels next to an invalid one left out), gives the axis
    (half the angle of ``(sum gx^2 - gy^2, sum 2 gx gy)``) and its coherence, the length of
    that vector over ``sum gx^2 + gy^2``: 0 for gradients in every direction alike, 1 for
    one direction only. Which end of the axis the Sun is at, the gradients cannot tell
    (a bowl lit from one side shades like a mound lit from the other).

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Brightness, any units (NaN = invalid).
    mask : ndarray, shape (H, W), bool, optional
        Valid pixels (default: the finite ones).

    Returns
    -------
    axis_deg : float
        ``atan2(dv, du)`` of the axis, degrees in [0, 180); NaN without valid gradients.
    coherence : float
        In [0, 1]; 0 without valid gradients.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must have shape (H, W), got {img.shape}")
    if mask is not None and np.shape(mask) != img.shape:
        raise ValueError(f"mask {np.shape(mask)} must match image {img.shape}")
    valid = np.isfinite(img) if mask is None else (np.asarray(mask, bool) & np.isfinite(img))
    if valid.sum() < 16:
        return float("nan"), 0.0
    filled = np.where(valid, img, float(np.median(img[valid])))
    gx = cv2.Sobel(filled, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(filled, cv2.CV_32F, 0, 1, ksize=3)
    inner = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    gx, gy = gx[inner].astype(float), gy[inner].astype(float)
    j1, j2 = float(np.sum(gx * gx - gy * gy)), float(np.sum(2.0 * gx * gy))
    total = float(np.sum(gx * gx + gy * gy))
    if not total > 0:
        return float("nan"), 0.0
    return float((0.5 * math.degrees(math.atan2(j2, j1))) % 180.0), math.hypot(j1, j2) / total


def estimate_sun_azimuth(image, *, sun_elevation_deg: float, mask=None, n_azimuths: int = 12,
                         max_side_px: int = 512, fine_step_deg: float = 5.0,
                         radii_px=(4.0, 5.7, 8.0), n_peaks: int = 50,
                         axis_min_coherence: float = 0.15
                         ) -> tuple[float, np.ndarray, np.ndarray]:
    """The direction towards the Sun in an image of craters, from the image alone.

    For a lost camera whose attitude is unknown, the Sun's azimuth in the image cannot come
    from the pose. The craters give it. The image is reduced (area averaging) to at most
    ``max_side_px``.

    1. **Coarse**: :func:`detect_craters` runs at candidate azimuths, and the score is the
       sum of the confidences of what it detects. The rim fit wants the Sun-predicted edge
       signs on both halves of a rim, so the score is near zero away from the true azimuth.
       The candidates are the two ends of the :func:`shading_axis` of the reduced image when
       its coherence is at least ``axis_min_coherence`` (the detector then tells which end
       the Sun is at), else, or when neither end detects anything, ``n_azimuths`` evenly
       spaced azimuths.
    2. **Fine**: within ``360 / n_azimuths`` deg of the coarse best, in ``fine_step_deg``
       steps, the templates of ``radii_px`` (:func:`crater_template`) are correlated with the
       image. The score is the mean of the ``n_peaks`` highest local maxima of the
       correlation, refined by a parabola.

    (The templates alone, over the whole circle, do not do: they mistake the raised rims of
    a sparse scene, lit from the opposite side, for bowls, and on `crater_scene` test scenes
    of 40 craters come out 155-180 deg off.)

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Brightness (NaN = invalid).
    sun_elevation_deg : float
        The Sun's elevation, degrees (shapes the templates; a few degrees off do not matter).
    mask : ndarray, shape (H, W), bool, optional
        Valid pixels.
    n_azimuths : int, optional
        Coarse azimuths, evenly spaced.
    max_side_px : int, optional
    fine_step_deg : float, optional
    radii_px : sequence of float, optional
        Template radii of the fine search, px of the reduced image.
    n_peaks : int, optional
    axis_min_coherence : float, optional
        Least coherence of the shading axis for the two-candidate coarse step (``inf``:
        always the ``n_azimuths`` of them).

    Returns
    -------
    azimuth_deg : float
        ``atan2(dv, du)`` of the image direction towards the Sun, degrees in [0, 360); NaN
        when nothing crater-like is found at any azimuth.
    azimuths_deg, scores : ndarray, shape (2,) or (n_azimuths,)
        The coarse azimuths tried and their scores.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must have shape (H, W), got {img.shape}")
    if mask is not None and np.shape(mask) != img.shape:
        raise ValueError(f"mask {np.shape(mask)} must match image {img.shape}")
    az = np.arange(n_azimuths) * (360.0 / n_azimuths)
    valid = np.isfinite(img) if mask is None else (np.asarray(mask, bool) & np.isfinite(img))
    if valid.sum() < 16:
        return float("nan"), az, np.zeros(n_azimuths)
    lev = 0
    while max(img.shape) / 2.0**lev > max_side_px:
        lev += 1
    size = (max(1, img.shape[1] >> lev), max(1, img.shape[0] >> lev))
    fill = float(np.median(img[valid]))
    small = cv2.resize(np.where(valid, img, fill), size, interpolation=cv2.INTER_AREA)
    small_valid = cv2.resize(valid.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.99
    axis, coherence = shading_axis(small, small_valid)
    # the Sun is at one end of a coherent axis: try both; nothing at either, or no axis:
    # the evenly spaced azimuths
    tries = [np.array([axis, axis + 180.0]) % 360.0] if coherence >= axis_min_coherence else []
    for tried in [*tries, az]:
        az, scores = tried, np.zeros(len(tried))
        for k, a in enumerate(az):
            c = detect_craters(np.where(small_valid, small, np.nan), sun_azimuth_deg=float(a),
                               sun_elevation_deg=sun_elevation_deg, mask=small_valid,
                               options=DetectOptions(min_confidence=0.5))
            scores[k] = float(np.sum(c.confidence)) if len(c) else 0.0
        if scores.max() > 0:
            break
    if scores.max() <= 0:
        return float("nan"), az, scores
    best = az[int(np.argmax(scores))]
    step = 360.0 / n_azimuths
    fine = best + np.arange(-step, step + 1e-9, fine_step_deg)
    std, _, _ = standardise(small, small_valid)
    if std is None:
        return float(best % 360.0), az, scores
    fscore = np.zeros(len(fine))
    for k, a in enumerate(fine):
        peaks = []
        for r in radii_px:
            tmpl = _cached_template(round(float(r), 3), round(float(a) % 360.0, 2),
                                    round(float(sun_elevation_deg), 2))
            h = tmpl.shape[0] // 2
            if std.shape[0] <= tmpl.shape[0] or std.shape[1] <= tmpl.shape[1]:
                continue
            sc = _correlate(std, tmpl)
            ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * h + 1, 2 * h + 1))
            peaks.append(sc[(sc >= cv2.dilate(sc, ker)) & (sc > 0)])
        vals = np.sort(np.concatenate(peaks))[::-1][:n_peaks] if peaks else np.zeros(0)
        fscore[k] = float(vals.mean()) if len(vals) else 0.0
    b = int(np.argmax(fscore))
    frac = 0.0
    if 0 < b < len(fine) - 1:
        y0, y1, y2 = fscore[b - 1], fscore[b], fscore[b + 1]
        den = y0 - 2.0 * y1 + y2
        frac = float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5)) if den < 0 else 0.0
    return float((fine[b] + frac * fine_step_deg) % 360.0), az, scores


def detect_craters(image, *, sun_azimuth_deg: float, sun_elevation_deg: float = 30.0,
                   mask=None, gsd_km: float | None = None,
                   options: DetectOptions | None = None) -> Craters:
    """Detect craters in an image lit from a known direction.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Brightness (raw DN, I/F or contrast-normalised; NaN = invalid).
    sun_azimuth_deg : float
        Direction towards the Sun in the image, ``atan2(dv, du)``, degrees.
    sun_elevation_deg : float, optional
        The Sun's elevation above the local horizontal, degrees (shapes the templates).
    mask : ndarray, shape (H, W), bool, optional
        Valid pixels (True); see ``DetectOptions.min_valid_fraction``.
    gsd_km : float, optional
        Ground sample distance, km/px, for ``diameter_km`` (NaN without it).
    options : DetectOptions, optional
        The detector's settings (default ``DetectOptions()``).

    Returns
    -------
    Craters
        Sorted by decreasing confidence. Empty, with a warning, for an unusable image
        (blank, saturated, all-NaN, too small) or when nothing crater-like is found.

    Notes
    -----
    Runtime is dominated by the template correlations, about ``1.3 * scales_per_octave``
    full-resolution correlations with templates of at most 27 x 27 px.
    """
    o = DetectOptions() if options is None else options
    min_diameter_px = o.min_diameter_px
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"image must have shape (H, W), got {img.shape}")
    if mask is not None and np.shape(mask) != img.shape:
        raise ValueError(f"mask {np.shape(mask)} must match image {img.shape}")
    h, w = img.shape
    if min(h, w) < max(16, 2 * min_diameter_px):
        return Craters.empty(f"image too small ({w} x {h} px)")
    img = img.astype(np.float32)
    finite = np.isfinite(img)
    if not finite.any():
        return Craters.empty("image is all NaN")
    vals = img[finite]
    top = float(vals.max())
    if np.mean(vals >= top) > 0.5 and np.ptp(vals) > 0:
        return Craters.empty("image is saturated (more than half the pixels at the maximum)")
    std, valid, why = standardise(img, mask)
    if std is None:
        return Craters.empty(why)
    max_diameter_px = o.max_diameter_px
    if max_diameter_px is None:
        max_diameter_px = o.max_diameter_fraction * min(h, w)
    max_diameter_px = min(max_diameter_px, 0.95 * min(h, w))
    if max_diameter_px < min_diameter_px:
        return Craters.empty(f"image too small for craters >= {min_diameter_px} px")

    level_rmax = 8.0
    radii = _radii(min_diameter_px, max_diameter_px, o.scales_per_octave)
    levels = {0: _make_level(std, valid, 0)}
    if levels[0]["gref"] < _MIN_TEXTURE:
        # (e.g. a blank frame after a flat-field correction: smooth ramps only, whose
        # edges, measured against an almost zero median gradient, would look strong)
        return Craters.empty("image is blank (no texture: median gradient "
                             f"{levels[0]['gref']:.3f} MAD/px)")
    cands, maps = _template_candidates(std, valid, levels, radii, sun_azimuth_deg,
                                       sun_elevation_deg, options=o, level_radius_max=level_rmax)
    votes = _vote_candidates(levels, maps, sun_azimuth_deg,
                             min_diameter_px=o.vote_min_diameter_px, threshold=o.vote_threshold,
                             min_valid_fraction=o.min_valid_fraction)
    if len(cands) and len(votes):
        # the template candidates' vote score (at their radius and position), for the confidence
        cands[:, 5] = _vote_at(levels, maps, cands)
    if len(cands) == 0:
        return Craters.empty("no craters detected: no crater-like pattern under this Sun")
    cands = cands[np.argsort(-cands[:, 3])]
    n_raw = len(cands)
    cands = _nms(cands, dist_frac=0.5, ratio_max=1.8)[:o.max_candidates]
    n_vote = len(votes)
    if n_vote:
        votes = _nms(votes[np.argsort(-votes[:, 5])][:, [0, 1, 2, 5, 3, 4, 6]],
                     dist_frac=0.5, ratio_max=1.8)[:, [0, 1, 2, 4, 5, 3, 6]]
        cands = np.concatenate([cands, votes[:o.max_candidates]])

    fits = _fit_rims(std, valid, cands, sun_azimuth_deg, levels, n_rays=o.n_rays,
                     fit_ellipse=o.fit_ellipse, min_diameter_px=min_diameter_px,
                     max_diameter_px=max_diameter_px, amplitude_ref=o.amplitude_ref,
                     conf_weights=o.confidence_weights)
    if len(fits) == 0:
        return Craters.empty("no craters detected: no candidate had a rim consistent with "
                             "the Sun")
    # a crater cut by the image edge is kept while its centre is inside the image
    fits = fits[(fits[:, 6] >= o.min_confidence) & (fits[:, 0] >= 0) & (fits[:, 0] <= w)
                & (fits[:, 1] >= 0) & (fits[:, 1] <= h)]
    if len(fits) == 0:
        return Craters.empty(f"no craters detected above confidence {o.min_confidence}")
    fits = fits[np.argsort(-fits[:, 6])]
    fits = _nms_fits(fits)
    u, v, a, b, ang, diam, conf, ncc, agree, amp, vote, src, balance, contrast = fits.T
    dkm = diam * gsd_km if gsd_km else np.full(len(diam), np.nan)
    out = Craters(u, v, a, b, ang, diam, dkm, conf,
                  extra={"ncc": ncc, "rim_agreement": agree, "amplitude": amp, "vote": vote,
                         "from_votes": src > 0, "rim_balance": balance,
                         "rim_contrast": contrast})
    out.stats = {"n_peaks": n_raw, "n_vote_peaks": n_vote, "n_candidates": len(cands),
                 "n_fitted": len(fits), "n_from_votes": int(np.sum(src > 0))}
    return out


def _template_candidates(std, valid, levels, radii, sun_azimuth_deg, sun_elevation_deg, *,
                         options: DetectOptions, level_radius_max: float):
    """Peaks of the shaded-crater templates' correlation at each radius of ``radii`` (px).

    Each radius is correlated on the pyramid level that keeps it below ``level_radius_max``
    (levels made as needed, kept in ``levels``), with the fresh templates and, from
    ``shallow_min_diameter_px``, the shallow ones (the best correlation kept); local maxima
    above the size-dependent threshold whose square holds ``min_valid_fraction`` of valid
    pixels are candidates.

    Returns
    -------
    cands : ndarray (P, 7)
        Rows ``(u, v, r, ncc, amplitude, vote 0, source 0)`` in full-resolution px.
    maps : dict
        Radius -> ``(level, correlation, window contrast / its median)`` (the contrast None
        where no peak was found), for the vote candidates and scores.
    """
    o = options
    maps = {}  # radius -> (level, template correlation, window contrast / its median)
    cands = []
    for r in radii:
        lev = _level_for(r, level_radius_max)
        if lev not in levels:
            levels[lev] = _make_level(std, valid, lev)
        lim, lvalid_frac = levels[lev]["image"], levels[lev]["valid"]
        rl = r / 2.0**lev
        score = None
        family = [(float(dr), 0.04) for dr in o.template_depth_ratios]
        if 2.0 * r >= o.shallow_min_diameter_px:
            family += [(float(dr), 0.2 * float(dr)) for dr in o.shallow_depth_ratios]
        for dr, rr in family:
            tmpl = _cached_template(round(rl, 3), round(sun_azimuth_deg % 360.0, 2),
                                    round(sun_elevation_deg, 2), round(dr, 4), round(rr, 4))
            k = tmpl.shape[0] // 2
            if lim.shape[0] <= tmpl.shape[0] or lim.shape[1] <= tmpl.shape[1]:
                break
            sc = _correlate(lim, tmpl)
            score = sc if score is None else np.maximum(score, sc)
        if score is None:
            continue
        maps[float(r)] = (lev, score, None)
        thr = max(o.ncc_threshold, o.ncc_sigma / tmpl.shape[0])
        rad = max(1, int(round(0.5 * rl)))
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rad + 1, 2 * rad + 1))
        peaks = (score >= cv2.dilate(score, ker)) & (score >= thr)
        js, is_ = np.nonzero(peaks)
        if len(js) == 0:
            continue
        # footprint validity (box mean of the valid fraction at the template's centre)
        kr = int(math.ceil(rl))
        vf = cv2.boxFilter(lvalid_frac, -1, (2 * kr + 1, 2 * kr + 1), normalize=True)
        okv = vf[js, is_] >= o.min_valid_fraction
        js, is_ = js[okv], is_[okv]
        dx, dy = _subpixel_peaks(score, js, is_)
        scale = 2.0**lev
        # amplitude: how strong the crater pattern is against the image's texture at this
        # scale (correlation x window contrast / the median window contrast)
        box = (2 * k + 1, 2 * k + 1)
        m1 = cv2.boxFilter(lim, -1, box, borderType=cv2.BORDER_CONSTANT)
        m2 = cv2.boxFilter(lim * lim, -1, box, borderType=cv2.BORDER_CONSTANT)
        lstd = np.sqrt(np.maximum(m2 - m1 * m1, 0.0))
        sel = lvalid_frac > 0.99
        sub = lstd[::2, ::2][sel[::2, ::2]]  # (every 2nd row and column: plenty)
        ref = float(np.median(sub)) if sub.size else float(np.median(lstd))
        maps[float(r)] = (lev, score, lstd / max(ref, 1e-6))
        amp = score[js, is_] * lstd[js, is_] / max(ref, 1e-6)
        cands.append(np.c_[(is_ + 0.5 + dx) * scale, (js + 0.5 + dy) * scale,
                           np.full(len(js), r), score[js, is_], amp, np.zeros(len(js)),
                           np.zeros(len(js))])
    return (np.concatenate(cands) if cands else np.zeros((0, 7))), maps


def _vote_candidates(levels, maps, sun_az_deg, *, min_diameter_px, threshold,
                     min_valid_fraction, level_radius_max=8.0):
    """Candidates of Sun-signed gradient voting (:mod:`pipeline.detect.crater_candidates`).

    For the radii of ``maps`` of at least ``min_diameter_px / 2``, on the pyramid levels that
    keep them at ``level_radius_max / 2 .. level_radius_max`` px; rows (u, v, r, ncc,
    amplitude, vote, 1) in full-resolution px, with the template correlation and amplitude at
    the peak. The vote maps are kept in ``levels`` (key ``"votes"``) for :func:`_vote_at`.
    """
    from pipeline.detect.crater_candidates import sun_gradient_votes, vote_peaks

    by_level = {}
    for r in sorted(maps):
        if 2.0 * r < min_diameter_px:
            continue
        by_level.setdefault(_level_for(r, level_radius_max), []).append(r)
    rows = []
    for lev, rs in by_level.items():
        if lev not in levels:
            continue
        L = levels[lev]
        scale = 2.0**lev
        rl = np.array(rs) / scale
        V = sun_gradient_votes(L["gx"], L["gy"], radii_px=rl, sun_azimuth_deg=sun_az_deg,
                               valid=L["valid"] > 0.99)
        L["votes"] = dict(zip(rs, V, strict=True))
        pk = vote_peaks(V, radii_px=rl, threshold=threshold)
        if len(pk) == 0:
            continue
        ii = np.clip((pk[:, 0] - 0.5).astype(int), 0, V.shape[2] - 1)
        jj = np.clip((pk[:, 1] - 0.5).astype(int), 0, V.shape[1] - 1)
        kr = np.ceil(pk[:, 2]).astype(int)
        vf = np.array([L["valid"][max(0, j - k):j + k + 1, max(0, i - k):i + k + 1].mean()
                       for i, j, k in zip(ii, jj, kr, strict=True)])
        ok = vf >= min_valid_fraction
        pk, ii, jj = pk[ok], ii[ok], jj[ok]
        r_full = pk[:, 2] * scale
        ncc = np.zeros(len(pk))
        amp = np.zeros(len(pk))
        for r in rs:
            sel = np.isclose(r_full, r)
            lev_t, sc, contrast = maps[r]
            if not sel.any() or contrast is None or lev_t != lev:
                continue
            ncc[sel] = sc[jj[sel], ii[sel]]
            amp[sel] = ncc[sel] * contrast[jj[sel], ii[sel]]
        rows.append(np.c_[pk[:, 0] * scale, pk[:, 1] * scale, r_full, ncc, amp, pk[:, 3],
                          np.ones(len(pk))])
    return np.concatenate(rows) if rows else np.zeros((0, 7))


def _vote_at(levels, maps, cands):
    """Vote score of each candidate row (u, v, r, ...) at its radius and pixel (0 if none)."""
    out = np.zeros(len(cands))
    for r in np.unique(cands[:, 2]):
        lev = _level_for(r, 8.0)
        V = levels.get(lev, {}).get("votes", {}).get(float(r))
        if V is None:
            continue
        sel = cands[:, 2] == r
        scale = 2.0**lev
        i = np.clip((cands[sel, 0] / scale).astype(int), 0, V.shape[1] - 1)
        j = np.clip((cands[sel, 1] / scale).astype(int), 0, V.shape[0] - 1)
        out[sel] = V[j, i]
    return out


#: Logistic model of the confidence: weights of the columns of :func:`confidence_features`.
#: Fitted by ``python bench/bench_detect.py --seed 7 --fit-confidence`` (maximum likelihood
#: with a unit Gaussian prior on all but the intercept) on the detections of the seed-7
#: simulated frames at ``min_confidence`` 0, labelled 1 when they match a visible or hidden
#: (distractor) crater one-to-one; the seed-5 benchmark is held out.
CONFIDENCE_WEIGHTS = (-14.679, 6.743, 10.283, 1.039, 1.507, 1.717, 1.113, -0.445, 3.026,
                      -1.401, 0.120, 0.268)
CONFIDENCE_FEATURES = ("intercept", "ncc", "agreement", "log_amplitude", "vote", "log_d20",
                       "from_votes", "balance", "log_contrast", "agreement_x_log_d20",
                       "log_amplitude_x_log_d20", "log_contrast_x_log_d20")


def rim_confidence(*, ncc, agreement, amplitude, vote, diameter_px, from_votes, balance,
                   contrast, weights=None) -> np.ndarray:
    """Probability that a rim fit is a crater (logistic model of its evidence).

    Parameters
    ----------
    ncc : array_like, shape (N,)
        Template correlation at the candidate (-1..1).
    agreement : array_like, shape (N,)
        Share of the judged rays whose rim point lies on the fitted rim (0..1).
    amplitude : array_like, shape (N,)
        Pattern amplitude (correlation x window contrast / the median window contrast) over
        its reference (``amplitude_ref`` of :func:`detect_craters`).
    vote : array_like, shape (N,)
        Score of Sun-signed gradient voting (:func:`pipeline.detect.crater_candidates.
        sun_gradient_votes`) at the candidate, 0 where not computed.
    diameter_px : array_like, shape (N,)
        Fitted diameter, px.
    from_votes : array_like, shape (N,)
        1 for candidates of the voting, 0 for template peaks.
    balance : array_like, shape (N,)
        The smaller of the agreements on the Sun-side and the far half of the rim (0..1).
    contrast : array_like, shape (N,)
        Median edge strength of the agreeing rays over the median gradient of the image.
    weights : sequence of float, optional
        One weight per :data:`CONFIDENCE_FEATURES` (default :data:`CONFIDENCE_WEIGHTS`).

    Returns
    -------
    ndarray, shape (N,)
        Confidence, 0..1.
    """
    w = np.asarray(CONFIDENCE_WEIGHTS if weights is None else weights, float)
    if w.shape != (len(CONFIDENCE_FEATURES),):
        raise ValueError(f"confidence weights must have {len(CONFIDENCE_FEATURES)} entries, "
                         f"got {w.shape}")
    X = confidence_features(ncc=ncc, agreement=agreement, amplitude=amplitude, vote=vote,
                            diameter_px=diameter_px, from_votes=from_votes, balance=balance,
                            contrast=contrast)
    return 1.0 / (1.0 + np.exp(-(X @ w)))


def confidence_features(*, ncc, agreement, amplitude, vote, diameter_px, from_votes, balance,
                        contrast) -> np.ndarray:
    """Design matrix of :func:`rim_confidence`, shape (N, 12): :data:`CONFIDENCE_FEATURES`.

    Arguments as :func:`rim_confidence` (arrays of shape (N,)).
    """
    ncc = np.asarray(ncc, float).reshape(-1)
    agree = np.clip(np.asarray(agreement, float).reshape(-1), 0, 1)
    lamp = np.log(np.clip(np.asarray(amplitude, float).reshape(-1), 0.05, 3.0))
    ld = np.log(np.asarray(diameter_px, float).reshape(-1) / 20.0)
    lcon = np.log(np.clip(np.asarray(contrast, float).reshape(-1), 0.05, 10.0))
    return np.c_[np.ones_like(ncc), np.clip(ncc, 0, 1), agree, lamp,
                 np.clip(np.asarray(vote, float).reshape(-1), 0, 3), ld,
                 np.asarray(from_votes, float).reshape(-1),
                 np.clip(np.asarray(balance, float).reshape(-1), 0, 1), lcon,
                 agree * ld, lamp * ld, lcon * ld]


def _make_level(std, valid, lev):
    img, vf = std, valid.astype(np.float32)
    for _ in range(lev):
        hh, ww = img.shape
        size = (max(1, ww // 2), max(1, hh // 2))
        img = cv2.resize(img[: 2 * size[1], : 2 * size[0]], size, interpolation=cv2.INTER_AREA)
        vf = cv2.resize(vf[: 2 * size[1], : 2 * size[0]], size, interpolation=cv2.INTER_AREA)
    sm = cv2.GaussianBlur(img, (0, 0), 1.0)
    gx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    # no edges from the border of the valid area (the step to the fill value there is not a
    # crater's): gradients within 3 px of an invalid pixel are set to 0
    inner = cv2.erode((vf > 0.99).astype(np.uint8), np.ones((7, 7), np.uint8),
                      borderType=cv2.BORDER_CONSTANT, borderValue=1) > 0
    if not inner.all():
        gx = np.where(inner, gx, 0.0).astype(np.float32)
        gy = np.where(inner, gy, 0.0).astype(np.float32)
    # (median gradient over the valid pixels; every 3rd row and column is plenty)
    mag = np.hypot(gx[::3, ::3], gy[::3, ::3])[vf[::3, ::3] > 0.99]
    gref = float(np.median(mag)) if mag.size else 1.0
    return {"image": img, "valid": vf, "gx": gx, "gy": gy, "gref": max(gref, 1e-6)}


def _nms(cands, *, dist_frac, ratio_max):
    """Greedy suppression: rows (u, v, r, score), the better of two conflicting rows kept.

    Two rows conflict when their centres are closer than ``dist_frac`` times the smaller
    radius and their radii differ by at most ``ratio_max``. Solved in rounds (a row is kept
    when it beats all its live conflicting rows; the rows it beats are dropped), which gives
    the same result as the sequential greedy pass, vectorised.
    """
    from scipy.spatial import cKDTree

    n = len(cands)
    if n == 0:
        return cands
    tree = cKDTree(cands[:, :2])
    nbrs = tree.query_ball_point(cands[:, :2], dist_frac * cands[:, 2], return_sorted=False)
    counts = np.fromiter((len(x) for x in nbrs), int, n)
    ii = np.repeat(np.arange(n), counts)
    jj = np.fromiter((j for x in nbrs for j in x), int, int(counts.sum()))
    rmin = np.minimum(cands[ii, 2], cands[jj, 2])
    rmax = np.maximum(cands[ii, 2], cands[jj, 2])
    dist = np.hypot(cands[ii, 0] - cands[jj, 0], cands[ii, 1] - cands[jj, 1])
    sel = (ii != jj) & (rmax / rmin <= ratio_max) & (dist < dist_frac * rmin)
    ii, jj = ii[sel], jj[sel]
    # rank: higher score first, ties by index
    rank = np.empty(n, int)
    rank[np.lexsort((np.arange(n), -cands[:, 3]))] = np.arange(n)
    state = np.zeros(n, np.int8)  # 0 live, 1 kept, -1 dropped
    while True:
        live = state == 0
        if not live.any():
            break
        lp = live[ii] & live[jj]
        beaten = np.zeros(n, bool)
        beaten[ii[lp & (rank[jj] < rank[ii])]] = True
        winners = live & ~beaten
        state[winners] = 1
        lose = np.zeros(n, bool)
        lose[jj[winners[ii] & (state[jj] == 0)]] = True
        state[lose] = -1
    keep = np.flatnonzero(state == 1)
    return cands[keep[np.argsort(rank[keep])]]


def _nms_fits(fits):
    """Suppress duplicate fits, best confidence kept.

    Duplicates: the same rim found from two candidates (centres within 0.35 radii, radii
    within 25 %), and a smaller circle lying inside a larger, at least as confident one
    and at least 0.35 of its radius (an inner wall or shadow of the larger crater taken for
    a crater of its own).
    """
    if len(fits) == 0:
        return fits
    rows = np.c_[fits[:, 0], fits[:, 1], fits[:, 5] / 2.0]
    order = np.argsort(-fits[:, 6], kind="stable")
    ku = np.empty(len(fits))
    kv = np.empty(len(fits))
    kr = np.empty(len(fits))
    kept = []
    for k in order:
        u, v, r = rows[k]
        n = len(kept)
        if n:
            dist = np.hypot(ku[:n] - u, kv[:n] - v)
            rj = kr[:n]
            rmin, rmax = np.minimum(r, rj), np.maximum(r, rj)
            dup = (rmax / rmin < 1.25) & (dist < 0.35 * rmin)
            inside = (rj > r) & (r >= 0.35 * rj) & (dist + r <= 1.1 * rj)
            if np.any(dup | inside):
                continue
        ku[n], kv[n], kr[n] = u, v, r
        kept.append(k)
    return fits[np.array(kept, int)]


def _fit_rims(std, valid, cands, sun_az_deg, levels, *, n_rays, fit_ellipse,
              min_diameter_px, max_diameter_px, amplitude_ref, conf_weights):
    """Rim fit for every candidate; rows (u, v, a, b, angle, diam, conf, ncc, agreement,
    amplitude, vote, from_votes)."""
    theta = np.arange(n_rays) * (2 * math.pi / n_rays)
    ct, st = np.cos(theta), np.sin(theta)
    az = math.radians(sun_az_deg)
    # cos of the angle between the ray and the direction *away* from the Sun
    cos_phi = ct * -math.cos(az) + st * -math.sin(az)
    use = np.abs(cos_phi) >= 0.3
    theta, ct, st, cos_phi = theta[use], ct[use], st[use], cos_phi[use]
    use = use[use]
    rel = np.linspace(0.6, 1.5, 28)
    out = []
    by_level = {}
    for c in cands:
        lev = _level_for(c[2], _RIM_LEVEL_RMAX)
        by_level.setdefault(lev, []).append(c)
    for lev, group in by_level.items():
        if lev not in levels:
            levels[lev] = _make_level(std, valid, lev)
        L = levels[lev]
        scale = 2.0**lev
        g = np.array(group)
        u = g[:, 0] / scale
        v = g[:, 1] / scale
        r = g[:, 2] / scale
        for it in range(3):
            # (the first pass, over all candidates, only prunes and recentres: every other
            # ray, half the samples along each)
            k = 2 if it == 0 else 1
            pu, pv, pw, ok_ray, ray_in, best = _rim_points(L, u, v, r, ct[::k], st[::k],
                                                           cos_phi[::k], use[::k], rel[::k])
            nu, nv, nr = _fit_circles(pu, pv, pw)
            bad = ~np.isfinite(nr) | (nr <= 0)
            nu[bad], nv[bad], nr[bad] = u[bad], v[bad], r[bad]
            # keep each update modest: a candidate must not jump to another crater
            jump = np.hypot(nu - u, nv - v) > 0.5 * r
            nu[jump], nv[jump], nr[jump] = u[jump], v[jump], r[jump]
            nr = np.clip(nr, 0.7 * r, 1.4 * r)
            if it == 0:
                # cheap pruning: most rays must already see a Sun-consistent edge
                n_in = ray_in.sum(1)
                live = (ok_ray.sum(1) >= _PRUNE * n_in) & (n_in >= 0.5 * use[::2].sum()) & ~bad
                g, nu, nv, nr = g[live], nu[live], nv[live], nr[live]
            u, v, r = nu, nv, nr
            if len(u) == 0:
                break
        if len(u) == 0:
            continue
        # agreement: rays whose rim point lies within 12 % of the fitted radius
        dist = np.hypot(pu - u[:, None], pv - v[:, None])
        agree_ray = ok_ray & (np.abs(dist - r[:, None]) <= 0.12 * r[:, None] + 0.5)
        # (over the rays whose rim lies in valid pixels: craters cut by the image edge or a
        # mask are judged on their visible part)
        agree = agree_ray.sum(1) / np.maximum(ray_in.sum(1), 1)
        # both halves of the rim must be seen: the shadowed (Sun-side) and the lit one
        sun_side = cos_phi < 0
        halves = [agree_ray[:, m].sum(1) / np.maximum(ray_in[:, m].sum(1), 1)
                  for m in (sun_side, ~sun_side)]
        balance = np.minimum(*halves)
        # rim contrast: the agreeing rays' edge strength over the level's median gradient
        edge = np.where(agree_ray, best, np.nan)
        with warnings.catch_warnings():  # all-NaN rows (no agreeing ray) give 0
            warnings.simplefilter("ignore", RuntimeWarning)
            contrast = np.nan_to_num(np.nanmedian(edge, axis=1), nan=0.0) / L["gref"]
        a_ax, b_ax, ang = r.copy(), r.copy(), np.zeros_like(r)
        uu, vv = u.copy(), v.copy()
        if fit_ellipse:
            for n in range(len(u)):
                sel = agree_ray[n]
                if sel.sum() < 0.7 * ray_in[n].sum() or sel.sum() < 10:
                    continue
                pts = np.c_[pu[n, sel], pv[n, sel]].astype(np.float32)
                (eu, ev), (d1, d2), eang = cv2.fitEllipse(pts)
                ea, eb = max(d1, d2) / 2.0, min(d1, d2) / 2.0
                if (eb / max(ea, 1e-9) >= 0.6 and abs(ea - r[n]) < 0.2 * r[n]
                        and math.hypot(eu - u[n], ev - v[n]) < 0.15 * r[n]):
                    a_ax[n], b_ax[n] = ea, eb
                    ang[n] = (eang + (90.0 if d2 > d1 else 0.0)) % 180.0
                    uu[n], vv[n] = eu, ev
        ncc, amp, vote = g[:, 3], g[:, 4], g[:, 5]
        conf = rim_confidence(ncc=ncc, agreement=agree, amplitude=amp / amplitude_ref,
                              vote=vote, diameter_px=(a_ax + b_ax) * scale, from_votes=g[:, 6],
                              balance=balance, contrast=contrast, weights=conf_weights)
        diam = (a_ax + b_ax) * scale
        keep = ((agree > 0) & np.isfinite(uu) & (diam >= 0.8 * min_diameter_px)
                & (diam <= 1.2 * max_diameter_px))
        out.append(np.c_[uu * scale, vv * scale, a_ax * scale, b_ax * scale, ang, diam, conf,
                         ncc, agree, amp, vote, g[:, 6], balance, contrast][keep])
    if not out:
        return np.zeros((0, 14))
    return np.concatenate(out)


def _rim_points(L, u, v, r, ct, st, cos_phi, use, rel):
    """Per candidate and ray the strongest Sun-consistent radial edge (sub-pixel)."""
    s = len(rel)
    f32 = np.float32
    rad = r.astype(f32)[:, None, None] * rel.astype(f32)[None, None, :]
    xs = u.astype(f32)[:, None, None] + rad * ct.astype(f32)[None, :, None]
    ys = v.astype(f32)[:, None, None] + rad * st.astype(f32)[None, :, None]
    gx = _sample(L["gx"], xs, ys)
    gy = _sample(L["gy"], xs, ys)
    sgn = -np.sign(cos_phi).astype(f32)
    edge = gx * (sgn * ct.astype(f32))[None, :, None] + gy * (sgn * st.astype(f32))[None, :, None]
    k = np.argmax(edge, axis=2)
    best = np.take_along_axis(edge, k[..., None], 2)[..., 0]
    km = np.clip(k, 1, s - 2)
    a = np.take_along_axis(edge, (km - 1)[..., None], 2)[..., 0]
    b = np.take_along_axis(edge, km[..., None], 2)[..., 0]
    c = np.take_along_axis(edge, (km + 1)[..., None], 2)[..., 0]
    den = a - 2 * b + c
    off = np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)
    off = np.where((k > 0) & (k < s - 1), np.clip(off, -0.5, 0.5), 0.0)
    step = rel[1] - rel[0]
    rr = r[:, None] * (rel[0] + (k + off) * step)
    pu = u[:, None] + rr * ct[None, :]
    pv = v[:, None] + rr * st[None, :]
    # a ray is judged when its rim lies on valid pixels; it counts when its edge is clearly
    # there: positive and above the ray's typical level
    ray_in = _sample(L["valid"], u[:, None] + r[:, None] * ct[None, :],
                     v[:, None] + r[:, None] * st[None, :]) > 0.5
    typical = np.mean(np.abs(edge), axis=2)
    # on a short ray (a small crater) the smoothed edge fills much of the ray, so its mean
    # is close to its peak: the factor falls from 2 (rays of 16 px and more) to 1.3
    factor = np.clip(1.0 + (rel[-1] - rel[0]) * r / 16.0, _EDGE_FACTOR_MIN, 2.0)[:, None]
    ok = use[None, :] & ray_in & (best > 0.05) & (best > factor * typical)
    w = np.where(ok, best * np.abs(cos_phi)[None, :], 0.0)
    return pu, pv, w, ok, ray_in, best


def _sample(arr, xs, ys):
    """Bilinear samples of ``arr`` at CONVENTIONS (u, v) of any shape (0 outside)."""
    shp = xs.shape
    n = xs.size
    width = 4096
    rows = -(-n // width)
    mx = np.full(rows * width, -10.0, np.float32)
    my = np.full(rows * width, -10.0, np.float32)
    mx[:n] = xs.ravel() - 0.5
    my[:n] = ys.ravel() - 0.5
    out = cv2.remap(arr, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return out.ravel()[:n].reshape(shp)


def _fit_circles(pu, pv, pw, iterations: int = 3):
    """Weighted algebraic (Kasa) circle per row, with Tukey reweighting of the residuals."""
    n = pu.shape[0]
    cu, cv_, cr = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    w = pw.copy()
    for _ in range(iterations):
        sw = w.sum(1)
        okr = (w > 0).sum(1) >= 5
        a = np.stack([pu, pv, np.ones_like(pu)], -1)
        bvec = pu**2 + pv**2
        wa = a * w[..., None]
        ata = np.einsum("nki,nkj->nij", wa, a)
        atb = np.einsum("nki,nk->ni", wa, bvec)
        ata[~okr] = np.eye(3)
        atb[~okr] = 0.0
        try:
            sol = np.linalg.solve(ata, atb[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        cu = sol[:, 0] / 2.0
        cv_ = sol[:, 1] / 2.0
        cr = np.sqrt(np.maximum(sol[:, 2] + cu**2 + cv_**2, 0.0))
        cu[~okr] = np.nan
        res = np.hypot(pu - cu[:, None], pv - cv_[:, None]) - cr[:, None]
        scale = np.maximum(np.sqrt(np.sum(w * res**2, 1) / np.maximum(sw, 1e-9)), 0.05 * cr)
        t = res / (3.0 * scale[:, None])
        w = np.where(np.abs(t) < 1, pw * (1 - t**2) ** 2, 0.0)
    return cu, cv_, cr


# ---------------------------------------------------------------------------------------------
# Evaluation helper (benchmarks and tests)


def match_craters(det_uv, det_d, true_uv, true_d, *, max_dist_frac: float = 0.5,
                  max_diam_ratio: float = 1.5):
    """One-to-one matching of detections to true craters (greedy by distance).

    A pair matches when the centres are within ``max_dist_frac`` times the true diameter and
    the diameters within a factor ``max_diam_ratio``.

    Parameters
    ----------
    det_uv : array_like, shape (N, 2)
    det_d : array_like, shape (N,)
    true_uv : array_like, shape (M, 2)
    true_d : array_like, shape (M,)

    Returns
    -------
    pairs : ndarray, shape (K, 2), int
        (detection index, truth index).
    """
    du, dd = np.asarray(det_uv, float).reshape(-1, 2), np.asarray(det_d, float).reshape(-1)
    tu, td = np.asarray(true_uv, float).reshape(-1, 2), np.asarray(true_d, float).reshape(-1)
    if len(du) == 0 or len(tu) == 0:
        return np.zeros((0, 2), int)
    dist = np.hypot(du[:, None, 0] - tu[None, :, 0], du[:, None, 1] - tu[None, :, 1])
    ratio = np.maximum(dd[:, None], td[None, :]) / np.maximum(np.minimum(dd[:, None],
                                                                         td[None, :]), 1e-9)
    ok = (dist <= max_dist_frac * td[None, :]) & (ratio <= max_diam_ratio)
    cost = np.where(ok, dist / td[None, :] + 0.5 * np.log(ratio), np.inf)
    order = np.argsort(cost, axis=None)
    used_d, used_t, pairs = set(), set(), []
    for flat in order:
        i, j = divmod(int(flat), len(tu))
        if not np.isfinite(cost[i, j]):
            break
        if i in used_d or j in used_t:
            continue
        used_d.add(i)
        used_t.add(j)
        pairs.append((i, j))
    return np.array(pairs, int).reshape(-1, 2)


# ---------------------------------------------------------------------------------------------
# Looking straight down: a rotation homography for oblique views


def nadir_homography(K, R, center_km, ground_km, *, shape, gsd_km: float,
                     max_pixels: int = 4_000_000):
    """Homography from an oblique pinhole image to a virtual view along the local vertical.

    The virtual camera has the same centre, its boresight along the downward normal of the
    sphere at ``ground_km`` (so the tangent plane there is imaged at one scale and craters,
    circles on the ground, are near circles) and a focal length that gives ``gsd_km`` per
    pixel on that plane. Only the camera rotates, so the mapping is exactly the homography
    ``K_v R_v R^T K^-1``; its canvas holds the warped image.

    Parameters
    ----------
    K : array_like, shape (3, 3)
        Intrinsics of the (corrected, distortion-free) image, CONVENTIONS pixels.
    R : array_like, shape (3, 3)
        ``cam_from_world`` rotation.
    center_km : array_like, shape (3,)
    ground_km : array_like, shape (3,)
        Ground point whose tangent plane is made fronto-parallel (e.g. the image centre's).
    shape : tuple of int
        (H, W) of the image.
    gsd_km : float
        Wanted ground sample distance of the virtual view, km/px.
    max_pixels : int, optional
        The virtual canvas is coarsened to stay below this.

    Returns
    -------
    H : ndarray, shape (3, 3)
        Image (u, v, 1) -> virtual (u, v, 1), CONVENTIONS pixels.
    out_shape : tuple of int
        (H, W) of the virtual canvas.
    K_v, R_v : ndarray, shape (3, 3)
        Intrinsics and ``cam_from_world`` rotation of the virtual camera.
    tilt_deg : float
        Angle between the real boresight and the virtual one.
    """
    K = np.asarray(K, float)
    R = np.asarray(R, float)
    C = np.asarray(center_km, float)
    G = np.asarray(ground_km, float)
    n = G / np.linalg.norm(G)
    z = -n
    bore = R[2]
    tilt = math.degrees(math.acos(float(np.clip(bore @ z, -1, 1))))
    # keep the real image's "up" roughly: x axis from the real x projected on the new plane
    x = R[0] - (R[0] @ z) * z
    if np.linalg.norm(x) < 1e-9:
        x = R[1] - (R[1] @ z) * z
        x = np.cross(x, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    Rv = np.stack([x, y, z])
    alt = float((C - G) @ n)
    f_v = alt / gsd_km
    h, w = int(shape[0]), int(shape[1])
    corners = np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1],
                        [w / 2, 0, 1], [w, h / 2, 1], [w / 2, h, 1], [0, h / 2, 1]], float)
    M = Rv @ R.T @ np.linalg.inv(K)
    for _ in range(8):
        Kv = np.array([[f_v, 0, 0], [0, f_v, 0], [0, 0, 1.0]])
        p = (Kv @ M @ corners.T).T
        if np.any(p[:, 2] <= 0):
            raise ValueError("the image reaches the horizon of the virtual view")
        uv = p[:, :2] / p[:, 2:]
        lo, hi = uv.min(0), uv.max(0)
        size = np.ceil(hi - lo).astype(int)
        if size[0] * size[1] <= max_pixels:
            break
        f_v *= math.sqrt(max_pixels / (size[0] * size[1])) * 0.99
    Kv = np.array([[f_v, 0, -lo[0]], [0, f_v, -lo[1]], [0, 0, 1.0]])
    Hm = Kv @ M
    return Hm / Hm[2, 2], (int(size[1]), int(size[0])), Kv, Rv, tilt


def warp_homography(image, H, out_shape, *, nearest: bool = False, border_value=np.nan):
    """``cv2.warpPerspective`` with ``H`` in CONVENTIONS pixel coordinates.

    Parameters
    ----------
    image : ndarray, shape (H0, W0)
    H : array_like, shape (3, 3)
        Source (u, v, 1) -> destination (u, v, 1).
    out_shape : tuple of int
    nearest : bool, optional
    border_value : float, optional

    Returns
    -------
    ndarray, shape out_shape, float32
    """
    T = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
    Ti = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]])
    Hi = Ti @ np.asarray(H, float) @ T
    flag = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpPerspective(np.asarray(image, np.float32), Hi,
                               (int(out_shape[1]), int(out_shape[0])), flags=flag,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=float(border_value))


def apply_homography(H, uv) -> np.ndarray:
    """(N, 2) points through a 3 x 3 homography."""
    pts = np.asarray(uv, float).reshape(-1, 2)
    p = np.c_[pts, np.ones(len(pts))] @ np.asarray(H, float).T
    return p[:, :2] / p[:, 2:]
