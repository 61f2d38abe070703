"""Crater candidates from Sun-signed gradient voting (a radial-symmetry / Hough transform).

Under a known Sun, the brightness gradient on both halves of a crater's rim points towards
the Sun: on the Sun's side the rim separates the shadowed inner wall (dark) from the lit outer
flank (bright), so the gradient points outwards; on the far side the lit inner wall (bright)
meets the darker outer flank, so it points inwards, again towards the Sun. A gradient pixel
``p`` with unit gradient ``g`` (``g . s > 0``, ``s`` the unit vector towards the Sun in the
image) is therefore either on the Sun-side rim of a crater centred at ``p - r g`` or on the
far-side rim of one centred at ``p + r g``. Both votes are cast, into two accumulators per
radius; a crater collects votes in both, texture rarely does, so the score is the geometric
mean of the two (Gaussian-blurred) accumulators. This is independent of any template shape
(depth, rim height, degradation), which makes it a second candidate source beside the
matched templates of :mod:`pipeline.detect.crater_detection`; it is most useful for large degraded
craters, whose template correlation is weak.

Conventions: pixel (u, v) per CONVENTIONS; ``sun_azimuth_deg`` = ``atan2(dv, du)`` of the
image vector pointing towards the Sun.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["sun_gradient_votes", "vote_peaks"]


def sun_gradient_votes(gx, gy, *, radii_px, sun_azimuth_deg: float, valid=None,
                       strong_quantile: float = 0.7, blur_frac: float = 0.12) -> np.ndarray:
    """Vote maps of crater centres, one per radius, from Sun-signed gradient directions.

    Parameters
    ----------
    gx, gy : ndarray, shape (H, W)
        Brightness gradient along +u and +v (e.g. Sobel of a smoothed image), any units.
    radii_px : array_like, shape (R,)
        Rim radii to vote for, px of this image (at least 1).
    sun_azimuth_deg : float
        Direction towards the Sun in the image, ``atan2(dv, du)``, degrees.
    valid : ndarray, shape (H, W), bool, optional
        Pixels allowed to vote (default: all).
    strong_quantile : float, optional
        Only pixels whose Sun-weighted gradient ``|g| max(0, cos)`` exceeds this quantile of
        the valid pixels vote (0..1).
    blur_frac : float, optional
        Gaussian blur of the accumulators, as a fraction of the radius (at least 0.7 px).

    Returns
    -------
    ndarray, shape (R, H, W), float32
        Score per radius and centre pixel: the geometric mean of the Sun-side and far-side
        votes, divided by ``pi r`` times the median vote weight, so that a full rim of
        strong, Sun-consistent edges scores about 1 and a half-visible one about 0.5.
    """
    gx = np.asarray(gx, np.float32)
    gy = np.asarray(gy, np.float32)
    if gx.ndim != 2 or gx.shape != gy.shape:
        raise ValueError(f"gx {gx.shape} and gy {np.shape(gy)} must be equal (H, W) arrays")
    radii = np.asarray(radii_px, float).reshape(-1)
    if np.any(radii < 1):
        raise ValueError("radii_px must be >= 1 px")
    if valid is not None and np.shape(valid) != gx.shape:
        raise ValueError(f"valid {np.shape(valid)} must match gx {gx.shape}")
    h, w = gx.shape
    az = math.radians(sun_azimuth_deg)
    su, sv = math.cos(az), math.sin(az)
    mag = np.hypot(gx, gy)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.where(mag > 0, (gx * su + gy * sv) / mag, 0.0)
    wgt = mag * np.clip(cos, 0.0, None)
    ok = wgt > 0
    if valid is not None:
        ok &= np.asarray(valid, bool)
    out = np.zeros((len(radii), h, w), np.float32)
    if ok.sum() < 8:
        return out
    # (quantiles from every 3rd row and column: plenty, and cheaper)
    sub = wgt[::3, ::3][ok[::3, ::3]]
    thr = float(np.quantile(sub if sub.size >= 8 else wgt[ok], strong_quantile))
    sel = ok & (wgt > thr)
    js, is_ = np.nonzero(sel)
    if len(js) == 0:
        return out
    wv = wgt[js, is_]
    # cap the strongest edges (shadow boundaries) so one crater's shadow does not dominate
    cap = float(np.quantile(wv, 0.95))
    wv = np.minimum(wv, cap)
    ref = float(np.median(wv))
    nu = gx[js, is_] / mag[js, is_]
    nv = gy[js, is_] / mag[js, is_]
    pu, pv = is_ + 0.5, js + 0.5
    for k, r in enumerate(radii):
        acc = []
        for sign in (-1.0, 1.0):  # -1: Sun-side rim (centre behind), +1: far-side rim
            cu = np.floor(pu + sign * r * nu).astype(np.int64)
            cv_ = np.floor(pv + sign * r * nv).astype(np.int64)
            inb = (cu >= 0) & (cu < w) & (cv_ >= 0) & (cv_ < h)
            a = np.bincount(cv_[inb] * w + cu[inb], weights=wv[inb], minlength=h * w)
            a = a.reshape(h, w).astype(np.float32)
            s = max(0.7, blur_frac * r)
            # sum over a Gaussian window: blurred density x the window's area
            a = cv2.GaussianBlur(a, (0, 0), s) * (2.0 * math.pi * s * s)
            acc.append(a)
        out[k] = np.sqrt(np.maximum(acc[0], 0) * np.maximum(acc[1], 0)) / (math.pi * r * ref)
    return out


def vote_peaks(votes, *, radii_px, threshold: float, min_separation_frac: float = 0.5):
    """Local maxima of the vote maps of :func:`sun_gradient_votes`.

    Parameters
    ----------
    votes : ndarray, shape (R, H, W)
    radii_px : array_like, shape (R,)
        Radius of each map, px.
    threshold : float
        Lowest score kept.
    min_separation_frac : float, optional
        A peak must be the maximum within this fraction of its radius (in its own map) and
        at least as high as the same pixel in the two neighbouring radii.

    Returns
    -------
    ndarray, shape (N, 4)
        Rows ``(u_px, v_px, r_px, score)`` (CONVENTIONS pixel centres), best first.
    """
    votes = np.asarray(votes, np.float32)
    radii = np.asarray(radii_px, float).reshape(-1)
    if votes.ndim != 3 or votes.shape[0] != len(radii):
        raise ValueError(f"votes {votes.shape} must be (R, H, W) with R = {len(radii)}")
    rows = []
    for k, r in enumerate(radii):
        sc = votes[k]
        rad = max(1, int(round(min_separation_frac * r)))
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rad + 1, 2 * rad + 1))
        pk = (sc >= cv2.dilate(sc, ker)) & (sc >= threshold)
        if k > 0:
            pk &= sc >= votes[k - 1]
        if k < len(radii) - 1:
            pk &= sc >= votes[k + 1]
        js, is_ = np.nonzero(pk)
        if len(js):
            rows.append(np.c_[is_ + 0.5, js + 0.5, np.full(len(js), r), sc[js, is_]])
    if not rows:
        return np.zeros((0, 4))
    out = np.concatenate(rows)
    return out[np.argsort(-out[:, 3])]
