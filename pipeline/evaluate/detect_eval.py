"""Scoring crater detections against truth (benchmark and tests of stage ``detect``).

:func:`project_craters` puts craters (ME centres and diameters) into an image with a known
camera and pose: centre and rim ellipse (a circle of the crater's diameter on the sphere,
projected through the camera with its distortion, ellipse fitted by OpenCV).
:func:`score` matches detections to the truth one-to-one and reports recall, precision and F1
per diameter bin, centre and diameter errors. :func:`sun_frame_offsets` splits the centre
errors of matched craters into their components along and across the direction towards the
Sun and fits ``offset = constant + slope * D`` to tell a detector bias (which grows with the
crater, a fraction of D) from a pose error (a constant shift in px).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from pipeline.detect.crater_detection import match_craters
from pipeline.geometry.selenography import R_MOON_KM

__all__ = ["project_craters", "score", "sun_frame_offsets", "detection_labels", "fit_logistic",
           "pooled_rate_ci", "DEFAULT_BINS"]

#: Diameter bins, px (lower edges; the last is open).
DEFAULT_BINS = (10.0, 20.0, 40.0, 80.0, 160.0)


def project_craters(camera, pose, centres_km, diameters_km, *, radius_km: float = R_MOON_KM,
                    n_rim: int = 36) -> dict[str, np.ndarray]:
    """Project craters into an image.

    Parameters
    ----------
    camera : camera object
        :mod:`pipeline.geometry.camera` protocol (``project``, ``width``, ``height``).
    pose : pipeline.geometry.camera.Pose
    centres_km : array_like, shape (N, 3)
        Crater centres (ME, km), on the surface.
    diameters_km : array_like, shape (N,)
    radius_km : float, optional
    n_rim : int, optional
        Rim points per crater.

    Returns
    -------
    dict
        ``index (M,)`` (rows of the input inside the image, in front of the camera and on the
        visible hemisphere), ``u_px, v_px, a_px, b_px, angle_deg, diameter_px (M,)``.
    """
    from pipeline.geometry.camera import project_world

    X = np.asarray(centres_km, float).reshape(-1, 3)
    D = np.asarray(diameters_km, float).reshape(-1)
    out = {k: [] for k in ("index", "u_px", "v_px", "a_px", "b_px", "angle_deg", "diameter_px")}
    if len(X) == 0:
        return {k: np.zeros(0, int if k == "index" else float) for k in out}
    C = pose.center_km
    up = X / np.linalg.norm(X, axis=1, keepdims=True)
    facing = np.einsum("ij,ij->i", up, C - X) > 0
    uvc, front = project_world(camera, pose, X)
    w, h = camera.width, camera.height
    inside = front & facing & np.all(np.isfinite(uvc), 1) & (uvc[:, 0] >= 0) & \
        (uvc[:, 0] < w) & (uvc[:, 1] >= 0) & (uvc[:, 1] < h)
    phi = np.linspace(0, 2 * np.pi, n_rim, endpoint=False)
    ref = np.array([0.0, 0.0, 1.0])
    for k in np.flatnonzero(inside):
        n = up[k]
        r0 = ref if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        t1 = np.cross(r0, n)
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        alpha = 0.5 * D[k] / radius_km
        rad = np.linalg.norm(X[k])
        rim = rad * (math.cos(alpha) * n[None] + math.sin(alpha) *
                     (np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2))
        uvr, fr = project_world(camera, pose, rim)
        if not np.all(fr) or not np.all(np.isfinite(uvr)):
            continue
        (eu, ev), (d1, d2), th = cv2.fitEllipse(uvr.astype(np.float32))
        out["index"].append(k)
        out["u_px"].append(float(uvc[k, 0]))
        out["v_px"].append(float(uvc[k, 1]))
        out["a_px"].append(max(d1, d2) / 2.0)
        out["b_px"].append(min(d1, d2) / 2.0)
        out["angle_deg"].append((th + (90.0 if d2 > d1 else 0.0)) % 180.0)
        out["diameter_px"].append((d1 + d2) / 2.0)
    return {k: np.asarray(v, int if k == "index" else float) for k, v in out.items()}


def score(det_uv, det_d, true_uv, true_d, *, min_diameter_px: float = 10.0,
          bins=DEFAULT_BINS, extra_uv=None, extra_d=None) -> dict:
    """Recall, precision, F1 (overall and per diameter bin), centre and diameter errors.

    Recall counts the truth craters of at least ``min_diameter_px`` that a detection matches
    (:func:`pipeline.detect.crater_detection.match_craters`). Precision counts the detections of at
    least ``min_diameter_px`` that match a truth crater of any size, or one of the ``extra``
    craters (real craters not part of the truth asked for, e.g. simulated distractors), so a
    correct detection of an uncatalogued crater is not a false positive.

    Parameters
    ----------
    det_uv : array_like, shape (N, 2)
    det_d : array_like, shape (N,)
        Detected diameters, px.
    true_uv : array_like, shape (M, 2)
    true_d : array_like, shape (M,)
    min_diameter_px : float, optional
    bins : sequence of float, optional
        Lower edges of the diameter bins, px.
    extra_uv : array_like, shape (K, 2), optional
    extra_d : array_like, shape (K,), optional

    Returns
    -------
    dict
        ``n_true, n_det, tp, recall, precision, f1, centre_err_px_median,
        diameter_err_pct_median, diameter_bias_pct, bins`` (a list of per-bin dicts), and
        ``centre_err_px, diameter_err_pct, matched_true`` (ndarrays over the matched truth
        craters of at least ``min_diameter_px``: centre error, px, signed diameter error, %,
        and the truth row), for pooling over images.
    """
    du, dd = np.asarray(det_uv, float).reshape(-1, 2), np.asarray(det_d, float).reshape(-1)
    tu, td = np.asarray(true_uv, float).reshape(-1, 2), np.asarray(true_d, float).reshape(-1)
    pairs = match_craters(du, dd, tu, td)
    matched_det = np.zeros(len(du), bool)
    matched_det[pairs[:, 0]] = True
    matched_true = np.zeros(len(tu), bool)
    matched_true[pairs[:, 1]] = True
    if extra_uv is not None and len(np.asarray(extra_d).reshape(-1)):
        rest = np.flatnonzero(~matched_det)
        p2 = match_craters(du[rest], dd[rest], np.asarray(extra_uv, float).reshape(-1, 2),
                           np.asarray(extra_d, float).reshape(-1))
        matched_det[rest[p2[:, 0]]] = True
    big_t = td >= min_diameter_px
    big_d = dd >= min_diameter_px
    tp_t = int(np.sum(matched_true & big_t))
    n_true, n_det = int(big_t.sum()), int(big_d.sum())
    recall = tp_t / n_true if n_true else float("nan")
    precision = float(np.sum(matched_det & big_d)) / n_det if n_det else float("nan")
    f1 = (2 * recall * precision / (recall + precision)
          if n_true and n_det and recall + precision > 0 else float("nan"))
    sel = pairs[big_t[pairs[:, 1]]] if len(pairs) else pairs
    ce = np.hypot(*(du[sel[:, 0]] - tu[sel[:, 1]]).T) if len(sel) else np.zeros(0)
    de = (dd[sel[:, 0]] / td[sel[:, 1]] - 1.0) * 100 if len(sel) else np.zeros(0)
    edges = list(bins) + [np.inf]
    per_bin = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        bt = (td >= lo) & (td < hi)
        bd = (dd >= lo) & (dd < hi)
        r = float(np.sum(matched_true & bt)) / bt.sum() if bt.sum() else float("nan")
        p = float(np.sum(matched_det & bd)) / bd.sum() if bd.sum() else float("nan")
        f = 2 * r * p / (r + p) if bt.sum() and bd.sum() and r + p > 0 else float("nan")
        per_bin.append({"d_min_px": lo, "d_max_px": hi if np.isfinite(hi) else None,
                        "n_true": int(bt.sum()), "n_det": int(bd.sum()), "recall": r,
                        "precision": p, "f1": f})
    return {"n_true": n_true, "n_det": n_det, "tp": tp_t, "recall": recall,
            "precision": precision, "f1": f1,
            "centre_err_px_median": float(np.median(ce)) if len(ce) else float("nan"),
            "diameter_err_pct_median": float(np.median(np.abs(de))) if len(de) else float("nan"),
            "diameter_bias_pct": float(np.median(de)) if len(de) else float("nan"),
            "bins": per_bin, "centre_err_px": ce, "diameter_err_pct": de,
            "matched_true": sel[:, 1] if len(sel) else np.zeros(0, int)}


def sun_frame_offsets(det_uv, det_d, true_uv, true_d, *, sun_azimuth_deg: float,
                      min_diameter_px: float = 10.0) -> dict:
    """Centre errors of matched craters in the Sun's frame of the image.

    Parameters
    ----------
    det_uv : array_like, shape (N, 2)
    det_d : array_like, shape (N,)
        Detected diameters, px.
    true_uv : array_like, shape (M, 2)
    true_d : array_like, shape (M,)
    sun_azimuth_deg : float
        Direction towards the Sun in the image, ``atan2(dv, du)``, degrees.
    min_diameter_px : float, optional
        Only truth craters at least this large are used.

    Returns
    -------
    dict
        ``along_px, across_px, diameter_px (K,)`` per matched pair (detected minus true;
        ``along`` > 0: the detection lies towards the Sun; ``across``: 90 deg counter-clockwise
        from it in (u, v)), and the summary ``n, along_median_px, across_median_px,
        along_median_frac_d`` (along / D), ``along_const_px, along_slope`` and
        ``across_const_px, across_slope`` (least squares ``offset = const + slope * D``:
        a detector bias shows as a slope, a pose error as a constant).
    """
    du, dd = np.asarray(det_uv, float).reshape(-1, 2), np.asarray(det_d, float).reshape(-1)
    tu, td = np.asarray(true_uv, float).reshape(-1, 2), np.asarray(true_d, float).reshape(-1)
    if len(du) != len(dd) or len(tu) != len(td):
        raise ValueError("det_uv/det_d and true_uv/true_d must have matching lengths")
    pairs = match_craters(du, dd, tu, td)
    pairs = pairs[td[pairs[:, 1]] >= min_diameter_px] if len(pairs) else pairs.reshape(0, 2)
    a = math.radians(sun_azimuth_deg)
    s = np.array([math.cos(a), math.sin(a)])
    c = np.array([-s[1], s[0]])
    off = du[pairs[:, 0]] - tu[pairs[:, 1]] if len(pairs) else np.zeros((0, 2))
    D = td[pairs[:, 1]] if len(pairs) else np.zeros(0)
    along, across = off @ s, off @ c
    out = {"along_px": along, "across_px": across, "diameter_px": D, "n": int(len(D))}
    nan = float("nan")
    out["along_median_px"] = float(np.median(along)) if len(D) else nan
    out["across_median_px"] = float(np.median(across)) if len(D) else nan
    out["along_median_frac_d"] = float(np.median(along / D)) if len(D) else nan
    for name, y in (("along", along), ("across", across)):
        if len(D) >= 3 and np.ptp(D) > 0:
            coef = np.linalg.lstsq(np.c_[np.ones_like(D), D], y, rcond=None)[0]
        else:
            coef = (nan, nan)
        out[f"{name}_const_px"], out[f"{name}_slope"] = float(coef[0]), float(coef[1])
    return out


def pooled_rate_ci(hits, totals, *, confidence: float = 0.95, n_resamples: int = 4000,
                   seed: int = 0) -> tuple[float, float]:
    """Confidence interval of a pooled rate ``sum(hits) / sum(totals)`` over images.

    A cluster bootstrap: whole images are resampled (:func:`scipy.stats.bootstrap`, paired,
    percentile method), so the interval carries the image-to-image variation of a benchmark
    set, not only the binomial noise of its craters (craters of one frame share its terrain,
    Sun and GSD and are not independent draws).

    Parameters
    ----------
    hits, totals : array_like, shape (N,)
        Per image: e.g. matched truth craters and truth craters (recall), or correct and all
        detections (precision).
    confidence : float, optional
    n_resamples : int, optional
    seed : int, optional
        Seeds the resampling.

    Returns
    -------
    (float, float)
        Lower and upper bound; NaN for fewer than 2 images or no totals.
    """
    from scipy.stats import bootstrap

    hits = np.asarray(hits, dtype=float)
    totals = np.asarray(totals, dtype=float)
    if hits.shape != totals.shape or hits.ndim != 1:
        raise ValueError(f"hits {hits.shape} and totals {totals.shape} must be equal 1-D shapes")
    if len(hits) < 2 or totals.sum() <= 0:
        return float("nan"), float("nan")

    def rate(h, t, axis=-1):
        tot = t.sum(axis=axis)
        return np.where(tot > 0, h.sum(axis=axis) / np.where(tot > 0, tot, 1.0), np.nan)

    res = bootstrap((hits, totals), rate, paired=True, vectorized=True, method="percentile",
                    confidence_level=confidence, n_resamples=n_resamples,
                    rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def detection_labels(det_uv, det_d, true_uv, true_d, *, extra_uv=None, extra_d=None):
    """Per detection: 1 if it matches a truth crater, 2 a hidden (extra) one, else 0.

    The same one-to-one matching as :func:`score` (truth first, then the extra craters for
    the detections left). Returns ``labels (N,) int`` and ``true_d (N,)`` (the matched truth
    crater's diameter, NaN where none).
    """
    du, dd = np.asarray(det_uv, float).reshape(-1, 2), np.asarray(det_d, float).reshape(-1)
    lab = np.zeros(len(dd), int)
    tdm = np.full(len(dd), np.nan)
    p = match_craters(du, dd, true_uv, true_d)
    if len(p):
        lab[p[:, 0]] = 1
        tdm[p[:, 0]] = np.asarray(true_d, float).reshape(-1)[p[:, 1]]
    if extra_uv is not None and len(np.asarray(extra_d).reshape(-1)):
        rest = np.flatnonzero(lab == 0)
        p2 = match_craters(du[rest], dd[rest], extra_uv, extra_d)
        lab[rest[p2[:, 0]]] = 2
    return lab, tdm


def fit_logistic(X, y, *, prior_sigma: float = 1.0) -> np.ndarray:
    """Logistic regression by maximum a posteriori (Gaussian prior on all but column 0).

    Parameters
    ----------
    X : array_like, shape (N, K)
        Design matrix, first column the intercept.
    y : array_like, shape (N,)
        Labels 0/1.
    prior_sigma : float, optional
        Standard deviation of the zero-mean Gaussian prior of the weights 1..K-1.

    Returns
    -------
    ndarray, shape (K,)
        Weights ``w``: ``P(y = 1) = 1 / (1 + exp(-X w))``.
    """
    from scipy.optimize import minimize

    X = np.asarray(X, float)
    y = np.asarray(y, float).reshape(-1)
    if X.ndim != 2 or len(X) != len(y):
        raise ValueError(f"X {X.shape} must be (N, K) with N = len(y) = {len(y)}")
    lam = np.r_[0.0, np.full(X.shape[1] - 1, 1.0 / prior_sigma**2)]

    def nll(w):
        z = X @ w
        p = 1.0 / (1.0 + np.exp(-z))
        f = np.sum(np.logaddexp(0.0, z) - y * z) + 0.5 * np.sum(lam * w * w)
        return f, X.T @ (p - y) + lam * w

    res = minimize(nll, np.zeros(X.shape[1]), jac=True, method="L-BFGS-B")
    return res.x
