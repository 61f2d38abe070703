"""Crater identification: which catalogue crater each detection is.

Two modes (:func:`choose_mode` picks one from the prior's uncertainty):

* **tracking** (:func:`identify_tracking`): the prior pose predicts where each catalogue crater
  falls in the image and how large it is; the prior covariance, propagated to each predicted
  position, gives per-crater position gates and the altitude uncertainty a size gate; all the
  (detection, catalogue) pairs inside the gates are candidates, a 2D similarity found by a
  Hough vote and by sampled pairs (:func:`prealign_similarity`) thins them, a RANSAC over
  poses (pycolmap P3P LO-RANSAC) keeps the consistent subset, and guided matching at the
  estimated pose completes it (one-to-one, nearest first).
* **lost-in-space** (:func:`identify_lost`, index in :mod:`pipeline.identify.triad_index`): the
  detections are put on the ground of a nadir-looking camera at the prior altitude (this
  removes most of the sphere's curvature at wide angles; the yaw stays free), the similarity
  invariants of their triads are looked up in an index built offline from the catalogue, each
  hit votes for the sub-camera point, scale and rotation it implies, the densest cluster near
  the prior keeps its hits, whose P3P poses are verified by counting the detections they put
  on catalogue craters of the right size; the best pose is completed by guided matching and a
  RANSAC resection as in tracking.

Image coordinates here are ideal pinhole pixels (see :mod:`pipeline.resect.resection`).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pipeline.core.chisquare import chi2_isf
from pipeline.geometry.selenography import R_MOON_KM
from pipeline.identify.options import LostOptions, MatchOptions, TrackingOptions
from pipeline.identify.triad_index import TriadIndex, tangent_plane_many, triad_invariants
from pipeline.resect.noise import sigma_model
from pipeline.resect.resection import (
    PoseEstimate,
    estimate_pose,
    project_points,
    reprojection_jacobian,
    rim_centre_offset_px,
)

__all__ = [
    "Identification",
    "choose_mode",
    "prior_covariance",
    "predict_catalogue",
    "gate_candidates",
    "guided_matching",
    "prealign_similarity",
    "iter_prealignments",
    "hough_similarity",
    "identify_tracking",
    "identify_lost",
    "hypothesis_support",
    "nadir_ground",
    "tilt_hypotheses",
    "image_triads",
    "triad_hits",
    "nadir_votes",
]


@dataclass
class Identification:
    """Matches between detections and catalogue craters; falsy when none were found.

    Attributes
    ----------
    pairs : ndarray (P, 2) int
        ``(detection index, catalogue index)`` of each candidate match.
    inlier : ndarray (P,) bool
        Whether the final pose agrees with the match.
    pose : PoseEstimate
        The pose estimated with the matches (falsy when identification failed).
    mode : str
        ``"tracking"`` or ``"lost"``.
    n_candidates : int
        Number of gated candidate pairs before RANSAC.
    reason : str
        Why it failed, when it did.
    time_s : float
    info : dict
        Mode-specific diagnostics (numbers only).
    """

    pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))
    inlier: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    pose: PoseEstimate = field(default_factory=PoseEstimate)
    mode: str = ""
    n_candidates: int = 0
    reason: str = ""
    time_s: float = 0.0
    info: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.pose) and bool(self.inlier.any())

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inlier))


def choose_mode(position_sigma_km: float, attitude_sigma_deg: float, *, altitude_km: float,
                f_px: float, width: int, max_shift_fraction: float = 0.25) -> str:
    """``"tracking"`` when the prior's 3-sigma image shift is a small part of the image.

    The shift of the scene caused by the prior's uncertainty is about
    ``f (position_sigma / altitude + attitude_sigma)`` pixels; tracking gates stay selective
    while three times that is below ``max_shift_fraction`` of the image width.
    """
    shift_px = f_px * (position_sigma_km / max(altitude_km, 1e-6)
                       + np.radians(attitude_sigma_deg))
    return "tracking" if 3.0 * shift_px <= max_shift_fraction * width else "lost"


def prior_covariance(position_sigma_km: float, attitude_sigma_deg: float) -> np.ndarray:
    """Diagonal prior covariance of ``(phi [rad], C [km])``, shape (6, 6)."""
    return np.diag([np.radians(attitude_sigma_deg) ** 2] * 3 + [position_sigma_km ** 2] * 3)


def predict_catalogue(cat_xyz, cat_d_km, K, R, C, *, width: int, height: int,
                      margin_px: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Catalogue craters the pose puts inside the image (grown by a margin).

    Parameters
    ----------
    cat_xyz : array_like (N, 3), km; cat_d_km : array_like (N,)
    K : (3, 3); R : (3, 3) ``cam_from_world``; C : (3,) camera centre, km
    width, height : int
    margin_px : float
        Craters up to this far outside the image are kept.

    Returns
    -------
    idx : ndarray (M,) int
        Indices into the catalogue, of craters in front, on the visible hemisphere, inside.
    uv : ndarray (M, 2)
        Predicted ideal pixel positions.
    d_px : ndarray (M,)
        Predicted diameters, pixels.
    """
    X = np.asarray(cat_xyz, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"cat_xyz must be (N, 3), got {X.shape}")
    d_km = np.asarray(cat_d_km, dtype=float)
    if d_km.shape != (len(X),):
        raise ValueError(f"cat_d_km must be ({len(X)},), got {d_km.shape}")
    C = np.asarray(C, dtype=float)
    uv, z = project_points(K, R, -np.asarray(R) @ C, X)
    nrm = np.linalg.norm(X, axis=1)
    facing = np.einsum("ij,ij->i", X, C - X) > 0
    ok = (z > 0) & facing & (nrm > 0)
    ok &= (uv[:, 0] >= -margin_px) & (uv[:, 0] <= width + margin_px)
    ok &= (uv[:, 1] >= -margin_px) & (uv[:, 1] <= height + margin_px)
    idx = np.flatnonzero(ok)
    d_px = d_km[idx] * K[0, 0] / z[idx]
    return idx, uv[idx], d_px


def gate_candidates(det_uv, det_d_px, pred_uv, pred_d_px, pred_cov, *,
                    gate_alpha: float = 1e-4, size_sigma: float = 0.25,
                    size_gate_sigma: float = 3.5) -> np.ndarray:
    """Pairs (detection, prediction) inside position and size gates.

    Parameters
    ----------
    det_uv : (D, 2); det_d_px : (D,)
        Detections, pixels.
    pred_uv : (M, 2); pred_d_px : (M,)
        Predicted catalogue craters, pixels.
    pred_cov : (M, 2, 2)
        Covariance of each predicted-minus-detected position (prior + detection noise), px^2.
    gate_alpha : float
        A pair is kept when its Mahalanobis distance has a chi2 (2 dof) p-value >= this.
    size_sigma : float
        Standard deviation of ``log(d_det / d_pred)`` (detection, catalogue and altitude).
    size_gate_sigma : float
        Size gate in units of ``size_sigma``.

    Returns
    -------
    ndarray (P, 2) int
        ``(detection index, prediction index)`` pairs.
    """
    det_uv = np.asarray(det_uv, float).reshape(-1, 2)
    pred_uv = np.asarray(pred_uv, float).reshape(-1, 2)
    pred_cov = np.asarray(pred_cov, float).reshape(-1, 2, 2)
    if len(pred_cov) != len(pred_uv):
        raise ValueError("pred_cov must have one (2, 2) block per prediction")
    if len(det_uv) == 0 or len(pred_uv) == 0:
        return np.zeros((0, 2), int)
    g2 = chi2_isf(gate_alpha, 2)
    # coarse radius per prediction from its largest eigenvalue, then exact Mahalanobis test
    rad = np.sqrt(g2 * np.linalg.eigvalsh(pred_cov)[:, -1])
    near = cKDTree(det_uv).query_ball_point(pred_uv, rad)
    counts = np.fromiter(map(len, near), dtype=np.int64, count=len(near))
    # every (detection, prediction) pair inside the coarse radius, prediction-major
    i = np.fromiter(itertools.chain.from_iterable(near), dtype=np.int64, count=counts.sum())
    j = np.repeat(np.arange(len(pred_uv)), counts)
    info = np.linalg.inv(pred_cov)
    ld_det = np.log(np.maximum(np.asarray(det_d_px, float), 1e-6))
    ld_pred = np.log(np.maximum(np.asarray(pred_d_px, float), 1e-6))
    d = det_uv[i] - pred_uv[j]
    m2 = np.einsum("ni,nij,nj->n", d, info[j], d)
    ok = (m2 <= g2) & (np.abs(ld_det[i] - ld_pred[j]) <= size_gate_sigma * size_sigma)
    return np.stack([i[ok], j[ok]], axis=1).astype(int, copy=False)


def _checked_pairs(det_uv, pred_uv, cand):
    """``det_uv`` (D, 2), ``pred_uv`` (M, 2) as float and ``cand`` (P, 2) int indices into
    them, or ValueError."""
    det_uv, pred_uv = np.asarray(det_uv, float), np.asarray(pred_uv, float)
    for name, a in (("det_uv", det_uv), ("pred_uv", pred_uv)):
        if a.ndim != 2 or a.shape[1] != 2:
            raise ValueError(f"{name} must be (N, 2), got {a.shape}")
    cand = np.asarray(cand, int).reshape(-1, 2)
    if len(cand) and (cand.min() < 0 or cand[:, 0].max() >= len(det_uv)
                      or cand[:, 1].max() >= len(pred_uv)):
        raise ValueError("cand must index det_uv (column 0) and pred_uv (column 1)")
    return det_uv, pred_uv, cand


def prealign_similarity(det_uv, pred_uv, cand, *, tol_px: float = 20.0,
                        n_samples: int = 20000, max_log_scale: float = 0.3,
                        max_rotation_rad: float = 0.3, n_hypotheses: int = 1, seed: int = 0,
                        centre=None, hough: bool = True, max_scored: int = 2000):
    """The 2D similarities that bring most candidate predictions onto their detections.

    A prior pose error moves the whole predicted pattern almost rigidly (translation from
    position and pitch/roll, scale from range, rotation from yaw). Two searches find it even
    when most candidates are wrong: the Hough vote of :func:`hough_similarity` (first), then
    a 2-point RANSAC over the candidate pairs. The vote comes first because it needs no
    all-true sample: a dense frame with 1.2 % true candidates leaves the RANSAC without one,
    and its three best similarities there were chance patterns at scale 0.84, which the pose
    RANSAC turned into a pose 26 km off with 33 inliers (measured, docs/identify.md).

    Parameters
    ----------
    det_uv : (D, 2); pred_uv : (M, 2)
        Detections and predictions, pixels.
    cand : (P, 2) int
        Candidate pairs ``(detection, prediction)``.
    tol_px : float
        Residual under the similarity that counts as agreement (covers tilt and relief).
    n_samples : int
        Random 2-point samples tried. At the 3 % of true candidates a 10 km / 1 deg prior
        leaves on a real Apollo frame, 4,000 samples draw about 3 all-true ones and missed
        them all in one of the bench's draws; 20,000 draw five times as many.
    max_log_scale, max_rotation_rad : float
        Similarities outside these bounds are not considered.
    n_hypotheses : int
        How many distinct similarities to return, best first: a lower-ranked one is kept
        when at most half of its agreeing candidates agree with a better one (a chance
        pattern of a dense frame can outvote the true similarity, whose consensus the
        perspective of a wide field spreads).
    seed : int
    centre : (2,), optional
        Centre of the vote's scale and rotation grid, pixels (the principal point; default
        the mean of the predictions).
    hough : bool
        Put the Hough vote's similarity first (``n_hypotheses`` then counts it); the sampled
        ones follow when they share at most half of its agreeing candidates.
    max_scored : int
        With more candidates, the samples are first scored on this many of them (drawn with
        ``seed``) and the ``50 n_hypotheses`` best scored again on all (a dense frame's
        26,000 candidates: 1.07 -> 0.13 s).

    Returns
    -------
    list of (keep, m, c)
        ``keep`` (P,) bool: the candidates within ``tol_px`` of the similarity
        ``z_det = m z_pred + c`` (complex pixels). One entry, with every candidate kept,
        when no similarity was found.

    See Also
    --------
    iter_prealignments : the same, one at a time (the sampled similarities are searched
        only when more than the vote's is asked for).
    """
    return list(iter_prealignments(
        det_uv, pred_uv, cand, tol_px=tol_px, n_samples=n_samples, max_log_scale=max_log_scale,
        max_rotation_rad=max_rotation_rad, n_hypotheses=n_hypotheses, seed=seed, centre=centre,
        hough=hough, max_scored=max_scored))


def iter_prealignments(det_uv, pred_uv, cand, *, tol_px: float = 20.0,
                       n_samples: int = 20000, max_log_scale: float = 0.3,
                       max_rotation_rad: float = 0.3, n_hypotheses: int = 1, seed: int = 0,
                       centre=None, hough: bool = True, max_scored: int = 2000):
    """The similarities of :func:`prealign_similarity` (same parameters), yielded best first.

    The Hough vote's comes first; the 2-point RANSAC over the pairs runs only when a further
    one is asked for, so a consumer that stops after the first skips its cost (40-100 ms on
    a dense frame's 4,000-12,000 candidates). The sequence equals ``prealign_similarity``'s
    list, element by element.

    Returns
    -------
    iterator of (keep, m, c)
        As in :func:`prealign_similarity`; the inputs are checked at the call.
    """
    det_uv, pred_uv, cand = _checked_pairs(det_uv, pred_uv, cand)
    return _prealignments(det_uv, pred_uv, cand, tol_px=tol_px, n_samples=n_samples,
                          max_log_scale=max_log_scale, max_rotation_rad=max_rotation_rad,
                          n_hypotheses=n_hypotheses, seed=seed, centre=centre, hough=hough,
                          max_scored=max_scored)


def _prealignments(det_uv, pred_uv, cand, *, tol_px, n_samples, max_log_scale,
                   max_rotation_rad, n_hypotheses, seed, centre, hough, max_scored):
    """The generator of :func:`iter_prealignments` (inputs already checked)."""
    P = len(cand)
    none = (np.ones(P, bool), 1.0 + 0j, 0j)
    if P < 3:
        yield none
        return
    out = []
    if hough:
        centre = np.mean(pred_uv, axis=0) if centre is None else np.asarray(centre, float)
        keep, m, c, _ = hough_similarity(det_uv, pred_uv, cand, centre=centre, tol_px=tol_px,
                                         max_log_scale=max_log_scale,
                                         max_rotation_rad=max_rotation_rad)
        if keep.sum() >= 2:
            out.append((keep, m, c))
            yield out[-1]
            if len(out) == n_hypotheses:
                return
    zd = det_uv[cand[:, 0], 0] + 1j * det_uv[cand[:, 0], 1]
    zp = pred_uv[cand[:, 1], 0] + 1j * pred_uv[cand[:, 1], 1]
    rng = np.random.default_rng(seed)
    i = rng.integers(0, P, n_samples)
    j = rng.integers(0, P, n_samples)
    dp, dd = zp[j] - zp[i], zd[j] - zd[i]
    ok = (cand[i, 0] != cand[j, 0]) & (cand[i, 1] != cand[j, 1]) & (np.abs(dp) > 4 * tol_px)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        m = dd / dp
        ok &= np.isfinite(m) & (np.abs(m) > 0)
        ok &= np.abs(np.log(np.where(ok, np.abs(m), 1.0))) <= max_log_scale
        ok &= np.abs(np.angle(m)) <= max_rotation_rad
        c = zd[i] - m * zp[i]
    m, c = m[ok], c[ok]
    if len(m) == 0:
        if not out:
            yield none
        return

    def support(mm, cc, sel):
        return np.concatenate([
            (np.abs(zd[None, sel] - (mm[s:s + 512, None] * zp[None, sel] + cc[s:s + 512, None]))
             <= tol_px).sum(axis=1) for s in range(0, len(mm), 512)])

    if P > max_scored:  # dense frames: a preemptive score on a subset, then the best exactly
        pre = support(m, c, np.sort(rng.choice(P, max_scored, replace=False)))
        top = np.argsort(-pre, kind="stable")[: 50 * n_hypotheses]
        m, c = m[top], c[top]
    score = support(m, c, slice(None))
    order = np.argsort(-score, kind="stable")
    for k in order[: 50 * n_hypotheses]:
        keep = np.abs(zd - (m[k] * zp + c[k])) <= tol_px
        if all(np.count_nonzero(keep & kp) <= 0.5 * np.count_nonzero(keep) for kp, _, _ in out):
            out.append((keep, complex(m[k]), complex(c[k])))
            yield out[-1]
            if len(out) == n_hypotheses:
                return


def hough_similarity(det_uv, pred_uv, cand, *, centre, tol_px: float = 20.0,
                     max_log_scale: float = 0.3, max_rotation_rad: float = 0.3,
                     max_cells: int = 4_000_000):
    """The 2D similarity most candidate pairs vote for, by a Hough transform.

    Every candidate pair votes, for each scale and rotation about ``centre`` on a grid whose
    step moves a point at the candidates' largest distance from ``centre`` by ``tol_px``,
    for the translation that brings its prediction onto its detection, in translation cells
    of ``tol_px / 2`` summed two by two (a ``tol_px`` window); the least-squares refit on
    the winning cell's pairs takes out the grid's coarseness. Unlike
    random 2-point samples (:func:`prealign_similarity`), the vote does not need to draw two
    true pairs, so it finds the similarity when a dense frame leaves ~1 % of the candidates
    true (a 5 km / 1 deg prior over 1,265 predicted craters: 19,480 candidates for 242 true
    pairs; 20,000 samples draw about one all-true pair).

    Parameters
    ----------
    det_uv : (D, 2); pred_uv : (M, 2)
        Detections and predictions, pixels.
    cand : (P, 2) int
        Candidate pairs ``(detection, prediction)``.
    centre : (2,)
        Centre of the scale and rotation, pixels (the principal point).
    tol_px : float
        Window of the translation vote and residual that counts as agreement, pixels.
    max_log_scale, max_rotation_rad : float
        Extent of the scale (log) and rotation (rad) grid, each about 0.
    max_cells : int
        Votes, and accumulator cells, of one block of the grid (a memory bound).

    Returns
    -------
    keep : (P,) bool
        Candidates within ``tol_px`` of the winning similarity after a least-squares refit
        on them.
    m, c : complex
        The similarity ``z_det = m z_pred + c`` (complex pixels).
    votes : int
        Votes of the winning cell.
    """
    det_uv, pred_uv, cand = _checked_pairs(det_uv, pred_uv, cand)
    P = len(cand)
    if P < 3:
        return np.ones(P, bool), 1.0 + 0j, 0j, int(P)
    z0 = complex(centre[0], centre[1])
    zd = det_uv[cand[:, 0], 0] + 1j * det_uv[cand[:, 0], 1] - z0
    zp = pred_uv[cand[:, 1], 0] + 1j * pred_uv[cand[:, 1], 1] - z0
    step = tol_px / max(float(np.abs(zp).max()), tol_px)
    ls = np.arange(-np.floor(max_log_scale / step), np.floor(max_log_scale / step) + 1) * step
    rot = np.arange(-np.floor(max_rotation_rad / step),
                    np.floor(max_rotation_rad / step) + 1) * step
    grid = np.exp(ls[:, None] + 1j * rot[None, :]).ravel()
    cell = tol_px / 2.0
    # the translations t = z_det - m z_pred = (z_det - z_pred) - (m - 1) z_pred of one grid
    # point span at most this many cells: blocks of the grid sized to max_cells
    d0, reach = zd - zp, 2.0 * float(np.abs(grid - 1).max() * np.abs(zp).max())
    n_box = ((np.ptp(d0.real) + reach) / cell + 2) * ((np.ptp(d0.imag) + reach) / cell + 2)
    best_votes, best_m, best_t = -1, 1.0 + 0j, 0j
    per = int(max(1, min(max_cells // P, max_cells // n_box)))
    for s in range(0, len(grid), per):
        m = grid[s:s + per]
        t = zd[None, :] - m[:, None] * zp[None, :]
        x0, y0 = t.real.min(), t.imag.min()
        ix = np.floor((t.real - x0) / cell).astype(np.int64)
        iy = np.floor((t.imag - y0) / cell).astype(np.int64)
        nx, ny = int(ix.max()) + 2, int(iy.max()) + 2
        flat = (np.arange(len(m))[:, None] * nx + ix) * ny + iy
        H = np.bincount(flat.ravel(), minlength=len(m) * nx * ny).reshape(len(m), nx, ny)
        S = H[:, :-1, :-1] + H[:, 1:, :-1] + H[:, :-1, 1:] + H[:, 1:, 1:]
        k = int(np.argmax(S))
        if S.flat[k] > best_votes:
            g, a, b = np.unravel_index(k, S.shape)
            best_votes, best_m = int(S.flat[k]), m[g]
            best_t = complex(x0 + (a + 1) * cell, y0 + (b + 1) * cell)
    m, c = best_m, best_t
    keep = np.abs(zd - (m * zp + c)) <= tol_px
    for _ in range(2):  # least-squares similarity on the agreeing pairs
        if keep.sum() < 2:
            break
        A = np.c_[zp[keep], np.ones(int(keep.sum()))]
        m, c = np.linalg.lstsq(A, zd[keep], rcond=None)[0]
        keep = np.abs(zd - (m * zp + c)) <= tol_px
    return keep, complex(m), complex(c + z0 - m * z0), best_votes


def guided_matching(det_uv, det_d_px, cat_xyz, cat_d_km, K, R, C, *, width: int, height: int,
                    max_error_px: float, size_log_gate: float, error_rel: float = 0.0,
                    rim_centre: bool = False) -> np.ndarray:
    """One-to-one matches at a known pose, within a pixel and a size gate.

    Every (detection, predicted catalogue crater) pair closer than
    ``hypot(max_error_px, error_rel * D)`` (``D`` the crater's predicted diameter, px: a gate
    that grows with the catalogue's centre error, a fraction of the diameter) whose
    diameters agree within ``size_log_gate`` (in log) is a candidate; pairs are taken in order
    of increasing distance, each detection and each crater at most once. The size gate comes
    before the pairing: a small detection next to a matched crater, closer to its prediction,
    would otherwise take the match away (frames at the 8-match minimum then fail with the
    RANSAC's inliers in hand). The gate is the noise model of :mod:`pipeline.resect.noise`
    (:func:`~pipeline.resect.noise.sigma_model`) with ``max_error_px`` as its floor and
    ``error_rel`` as its growth: ``max_error_px / s`` times the noise ``hypot(s, r D)`` for
    ``error_rel = (max_error_px / s) r`` (:attr:`MatchOptions.gate_rel`).

    With ``rim_centre`` the catalogue craters are predicted at the centre of their projected
    rim ellipse (:func:`pipeline.resect.resection.rim_centre_offset_px`), where a detector that fits
    ellipses puts them, instead of at the projection of their centre (pixels apart for
    craters of tens of km off the boresight).

    Returns
    -------
    ndarray (P, 2) int
        ``(detection index, catalogue index)`` pairs.
    """
    det_uv = np.asarray(det_uv, float).reshape(-1, 2)
    idx, uv, d_px = predict_catalogue(cat_xyz, cat_d_km, K, R, C, width=width, height=height,
                                      margin_px=max_error_px)
    if len(idx) == 0 or len(det_uv) == 0:
        return np.zeros((0, 2), int)
    if rim_centre:
        uv = uv + rim_centre_offset_px(cat_xyz[idx], cat_d_km[idx], K, R, -np.asarray(R) @ C)
    gate = sigma_model(d_px, sigma_px=max_error_px, sigma_rel=error_rel)
    near = cKDTree(det_uv).sparse_distance_matrix(cKDTree(uv), float(gate.max()),
                                                  output_type="ndarray")
    if len(near) == 0:
        return np.zeros((0, 2), int)
    i, j, dist = near["i"], near["j"], near["v"]
    log_d = np.log(np.maximum(np.asarray(det_d_px, float).reshape(-1), 1e-6))
    ok = (np.abs(log_d[i] - np.log(np.maximum(d_px[j], 1e-6))) <= size_log_gate) \
        & (dist <= gate[j])
    i, j, dist = i[ok], j[ok], dist[ok]
    used_i, used_j, out = set(), set(), []
    for k in np.lexsort((j, i, dist)):  # nearest first (ties: by index, deterministic)
        if i[k] in used_i or j[k] in used_j:
            continue
        used_i.add(i[k])
        used_j.add(j[k])
        out.append((i[k], idx[j[k]]))
    return np.array(sorted(out), int).reshape(-1, 2)


def _refine_with_guided(det_uv, det_d_px, cat_xyz, cat_d_km, K, est: PoseEstimate, *,
                        width: int, height: int, match: MatchOptions, size_log_gate: float,
                        max_error_px: float | None = None, n_rounds: int = 2):
    """Alternate guided matching and resection from a first pose, at ``max_error_px``
    (default ``match.inlier_px``); the pairs and the last pose that succeeded."""
    thr = match.inlier_px if max_error_px is None else max_error_px
    pairs = np.zeros((0, 2), int)
    for _ in range(n_rounds):
        new = guided_matching(det_uv, det_d_px, cat_xyz, cat_d_km, K, est.R, est.center_km,
                              width=width, height=height, max_error_px=thr,
                              size_log_gate=size_log_gate, error_rel=match.gate_rel,
                              rim_centre=match.rim_centre)
        if len(new) < match.min_inliers:
            break
        uv_new = det_uv[new[:, 0]]
        if match.rim_centre:  # resect the ellipse-centre offsets away
            uv_new = uv_new - rim_centre_offset_px(cat_xyz[new[:, 1]], cat_d_km[new[:, 1]], K,
                                                   est.R, est.t)
        e2 = estimate_pose(uv_new, cat_xyz[new[:, 1]], K, method=match.method,
                           width=width, height=height, max_error_px=thr,
                           min_inliers=match.min_inliers, seed=match.seed)
        if not e2:
            break
        same = len(new) == len(pairs) and np.array_equal(new, pairs)
        pairs, est = new, e2
        if same:
            break
    return pairs, est


def _checked_detections(det_uv, det_d_px) -> tuple[np.ndarray, np.ndarray]:
    """``det_uv`` (D, 2) and ``det_d_px`` (D,) as float, or ValueError."""
    det_uv = np.asarray(det_uv, float)
    if det_uv.ndim != 2 or det_uv.shape[1] != 2:
        raise ValueError(f"det_uv must be (D, 2), got {det_uv.shape}")
    det_d_px = np.asarray(det_d_px, float)
    if det_d_px.shape != (len(det_uv),):
        raise ValueError(f"det_d_px must be ({len(det_uv)},), got {det_d_px.shape}")
    return det_uv, det_d_px


def _finished(out: Identification, t0: float, reason: str | None = None) -> Identification:
    """``out`` with its time (and, when given, why it failed)."""
    if reason is not None:
        out.reason = reason
    out.time_s = time.perf_counter() - t0
    return out


def identify_tracking(
    det_uv, det_d_px, cat_xyz, cat_d_km, K, *, width: int, height: int, prior_R, prior_C,
    position_sigma_km: float, attitude_sigma_deg: float, options: TrackingOptions | None = None,
    match: MatchOptions | None = None, radius_km: float = R_MOON_KM,
) -> Identification:
    """Identify detections from a good prior pose (tracking mode).

    Parameters
    ----------
    det_uv : array_like (D, 2)
        Detected crater centres, ideal pinhole pixels.
    det_d_px : array_like (D,)
        Detected diameters, pixels.
    cat_xyz : array_like (N, 3)
        Catalogue crater centres, ME km (a neighbourhood of the footprint is enough).
    cat_d_km : array_like (N,)
        Catalogue diameters, km.
    K : (3, 3); width, height : int
    prior_R, prior_C : (3, 3), (3,)
        Prior ``cam_from_world`` rotation and camera centre (km).
    position_sigma_km, attitude_sigma_deg : float
        Prior standard deviations (isotropic, per axis).
    options : TrackingOptions, optional
        The gates, the pre-alignment and when to stop trying pre-alignments (default
        ``TrackingOptions()``).
    match : MatchOptions, optional
        The gates' noise scale, RANSAC and guided matching (default ``MatchOptions()``).
    radius_km : float, optional
        The Moon's radius (``body.radius_km``), for the prior's altitude.

    Returns
    -------
    Identification
        ``pairs`` index the detections and the rows of ``cat_xyz``.
    """
    opt = TrackingOptions() if options is None else options
    mo = MatchOptions() if match is None else match
    t0 = time.perf_counter()
    det_uv, det_d_px = _checked_detections(det_uv, det_d_px)
    cat_xyz = np.asarray(cat_xyz, float)
    cat_d_km = np.asarray(cat_d_km, float)
    prior_R = np.asarray(prior_R, float)
    prior_C = np.asarray(prior_C, float)
    out = Identification(mode="tracking")
    idx, pred_uv, cand, size_sig, rel_range = _tracking_candidates(
        det_uv, det_d_px, cat_xyz, cat_d_km, K, width=width, height=height, prior_R=prior_R,
        prior_C=prior_C, position_sigma_km=position_sigma_km,
        attitude_sigma_deg=attitude_sigma_deg, options=opt, match=mo, radius_km=radius_km,
        info=out.info)
    if len(idx) < mo.min_inliers:
        return _finished(out, t0, f"only {len(idx)} catalogue craters predicted in the image")
    out.n_candidates = len(cand)
    if len(cand) < mo.min_inliers:
        return _finished(out, t0, f"only {len(cand)} candidate pairs inside the gates")
    # the similarity a prior error can cause: scale from the range error, rotation from the
    # yaw error (4 sigma each; never wider than the function's defaults)
    hyps = iter_prealignments(
        det_uv, pred_uv, cand, tol_px=opt.prealign_tol_px,
        max_log_scale=min(0.3, 4.0 * rel_range + 0.02),
        max_rotation_rad=min(0.3, 4.0 * np.radians(attitude_sigma_deg) + 0.01),
        n_hypotheses=4, seed=mo.seed, centre=K[:2, 2])
    h, keep, m, cand, est, n_tried = _best_prealigned_pose(
        hyps, det_uv, cat_xyz[idx], cand, K, width=width, height=height, match=mo,
        sure_fraction=opt.sure_fraction)
    out.info.update({"prealign_hypothesis": h, "n_prealign_hypotheses": n_tried,
                     "n_prealigned": int(keep.sum()), "prealign_scale": float(abs(m)),
                     "prealign_rotation_deg": float(np.degrees(np.angle(m)))})
    if not est:
        out.pose = est
        more = f" (and at the {n_tried - 1} next pre-alignments)" if n_tried > 1 else ""
        return _finished(out, t0, f"RANSAC over {len(cand)} candidates: {est.reason}{more}")
    pairs, est = _refine_with_guided(
        det_uv, det_d_px, cat_xyz, cat_d_km, K, est, width=width, height=height, match=mo,
        size_log_gate=opt.size_gate_sigma * size_sig)
    if len(pairs) == 0:
        # (a detection may pair with two catalogue rows of one crater, an unmerged
        # cross-source duplicate: RANSAC counts both, the one-to-one matching one)
        n_det_in = len(np.unique(cand[est.inliers, 0]))
        out.reason = (f"guided matching at the RANSAC pose ({est.n_inliers} inliers of "
                      f"{len(cand)} candidates, {n_det_in} distinct detections) found fewer "
                      f"than {mo.min_inliers} one-to-one matches")
        out.pose = PoseEstimate(method=est.method, reason=out.reason)
        return _finished(out, t0)
    out.pairs, out.inlier, out.pose = pairs, est.inliers.copy(), est
    out.info["n_ransac_inliers"] = int(est.n_inliers)
    return _finished(out, t0)


def _tracking_candidates(det_uv, det_d_px, cat_xyz, cat_d_km, K, *, width, height, prior_R,
                         prior_C, position_sigma_km, attitude_sigma_deg,
                         options: TrackingOptions, match: MatchOptions, radius_km: float,
                         info: dict):
    """The catalogue craters the prior predicts in the image and the (detection, prediction)
    pairs inside their gates.

    The prior covariance propagated to each predicted position plus the detection term
    ``gate_sigma_px^2 I`` gives the position gate; the size gate's sigma combines
    ``size_sigma`` with the relative range uncertainty. Fills ``info`` with the counts.

    Returns
    -------
    idx : (M,) int
        Rows of ``cat_xyz`` predicted in the image (grown by 4 sigma of the prior's shift).
    pred_uv : (M, 2)
    cand : (P, 2) int
        ``(detection, prediction)`` pairs (empty when fewer than ``min_inliers``
        predictions).
    size_sig : float
    rel_range : float
        Median of ``position_sigma_km / range`` over the predictions.
    """
    P = prior_covariance(position_sigma_km, attitude_sigma_deg)
    t_prior = -prior_R @ prior_C
    # margin: 4 sigma of the shift at the image centre
    rng_km = max(np.linalg.norm(prior_C) - radius_km, 1.0)
    shift = K[0, 0] * (position_sigma_km / rng_km + np.radians(attitude_sigma_deg))
    idx, pred_uv, pred_d = predict_catalogue(cat_xyz, cat_d_km, K, prior_R, prior_C,
                                             width=width, height=height, margin_px=4 * shift)
    if len(idx) < match.min_inliers:
        return idx, pred_uv, np.zeros((0, 2), int), 0.0, 0.0
    J = reprojection_jacobian(cat_xyz[idx], K, prior_R, t_prior)
    cov = J @ P @ np.transpose(J, (0, 2, 1)) + np.eye(2) * match.gate_sigma_px**2
    z = (cat_xyz[idx] @ prior_R.T + t_prior)[:, 2]
    rel_range = float(np.median(position_sigma_km / z))
    size_sig = np.hypot(options.size_sigma, np.median(position_sigma_km / z))
    cand = gate_candidates(det_uv, det_d_px, pred_uv, pred_d, cov,
                           gate_alpha=options.gate_alpha, size_sigma=size_sig,
                           size_gate_sigma=options.size_gate_sigma)
    info.update({"n_predicted": int(len(idx)), "n_candidates": int(len(cand)),
                 "prior_shift_px": float(shift)})
    return idx, pred_uv, cand, size_sig, rel_range


def _best_prealigned_pose(hyps, det_uv, pred_xyz, cand, K, *, width, height,
                          match: MatchOptions, sure_fraction: float):
    """The pose RANSAC on each pre-alignment of ``hyps`` (an iterator of ``(keep, m, c)``);
    the pose with the most inliers is kept, and the next pre-alignment is asked for only
    while no pose explains ``sure_fraction`` of its candidates' detections.

    Returns
    -------
    h, keep, m, cand, est, n_tried
        The chosen pre-alignment's rank, agreeing candidates and similarity, the candidates
        the RANSAC ran on, its pose (else the first one's failure) and how many were tried.
    """
    all_cand, chosen, n_best = cand, None, 0  # chosen: (h, keep, m, sub, est)
    n_tried = 0
    for h, (keep, m, _) in enumerate(hyps):
        n_tried = h + 1
        if keep.sum() < match.min_inliers and h > 0:
            continue  # (only the first falls back to every candidate)
        sub = all_cand[keep] if keep.sum() >= match.min_inliers else all_cand
        n_det = len(np.unique(sub[:, 0]))
        if n_best >= n_det:
            continue  # cannot beat the best pose so far
        # only a pose with more inliers than the best so far matters: its inlier ratio
        # bounds the RANSAC's trials (pycolmap's min_inlier_ratio)
        e = estimate_pose(det_uv[sub[:, 0]], pred_xyz[sub[:, 1]], K, method=match.method,
                          width=width, height=height, max_error_px=match.inlier_px,
                          min_inliers=match.min_inliers, seed=match.seed,
                          min_inlier_ratio=max(0.02, n_best / len(sub)))
        # the pose with the most inliers, else the first one's failure
        if chosen is None or (e and e.n_inliers > n_best):
            chosen = (h, keep, m, sub, e)
            n_best = e.n_inliers if e else 0
        if e and e.n_inliers >= sure_fraction * n_det:
            break  # this pose explains most of its detections: not a chance pattern
    return (*chosen, n_tried)


def nadir_ground(uv, K, alt_km: float, *, tilt_deg: float = 0.0,
                 tilt_azimuth_deg: float = 0.0,
                 radius_km: float = R_MOON_KM) -> tuple[np.ndarray, np.ndarray]:
    """Ground points of pixels seen by a camera over 0N 0E looking at nadir (or tilted).

    The camera is ``alt_km`` above the sphere of ``radius_km`` over 0N 0E (ME), image right
    = east, down = south; tilted from nadir by ``tilt_deg`` towards ``tilt_azimuth_deg``
    (degrees from image right towards image down, i.e. the boresight moves that way on the
    ground). The lost-in-space query compares triads on this ground, where most of the
    sphere's curvature at wide angles is taken out.

    Parameters
    ----------
    uv : array_like (N, 2)
        Ideal pinhole pixels.
    K : (3, 3)
    alt_km : float
    tilt_deg, tilt_azimuth_deg : float, optional
    radius_km : float, optional
        The Moon's radius (``body.radius_km``).

    Returns
    -------
    ground : ndarray (N, 3)
        ME km; NaN for rays that miss the sphere.
    range_km : ndarray (N,)
        Distance from the camera, km (NaN likewise).
    """
    xy = (np.asarray(uv, float) - K[:2, 2]) / np.diag(K)[:2]
    d_cam = np.c_[xy, np.ones(len(xy))]
    d = np.c_[-d_cam[:, 2], d_cam[:, 0], -d_cam[:, 1]]  # camera -> world (fake frame)
    if tilt_deg:
        # rotate about the horizontal axis perpendicular to the tilt direction (east, north)
        a = np.radians(tilt_azimuth_deg)
        toward = np.array([0.0, np.cos(a), -np.sin(a)])  # image (cos a, sin a) on the ground
        axis = np.cross(np.array([1.0, 0.0, 0.0]), toward)
        d = d @ Rotation.from_rotvec(-np.radians(tilt_deg) * axis).as_matrix().T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = np.array([radius_km + alt_km, 0.0, 0.0])
    b = d @ c
    disc = b * b - (c @ c - radius_km**2)
    with np.errstate(invalid="ignore"):
        s = -b - np.sqrt(disc)
    s[disc < 0] = np.nan
    return c + s[:, None] * d, s


def tilt_hypotheses(max_tilt_deg: float, step_deg: float) -> list[tuple[float, float]]:
    """Camera tilts from nadir tried by the lost-in-space query, nearest to nadir first.

    Rings at ``step, 2 step, ... <= max_tilt_deg``, each with azimuths about ``step`` apart
    along the ring (6 at the first), so that any tilt up to the largest ring lies within about
    ``step / 2`` of one of them; ``[(0, 0)]`` (nadir) first.

    Returns
    -------
    list of (tilt_deg, azimuth_deg)
    """
    out = [(0.0, 0.0)]
    if max_tilt_deg <= 0 or step_deg <= 0:
        return out
    for k in range(1, int(np.floor(max_tilt_deg / step_deg + 1e-9)) + 1):
        n = max(6, int(round(2 * np.pi * k)))
        out += [(k * step_deg, 360.0 * i / n) for i in range(n)]
    return out


def image_triads(det_xy, det_d, n_max: int, *, neighbours: int = 0) -> np.ndarray:
    """Triads of the ``n_max`` largest detections, shape (T, 3) of detection rows.

    Parameters
    ----------
    det_xy : ndarray, shape (D, 2) or (D, 3)
        Detection positions (image px, or ground km); NaN rows never take part.
    det_d : ndarray, shape (D,)
        Their diameters (any unit: only the order counts).
    n_max : int
        The largest detections used.
    neighbours : int, optional
        With ``k > 0``, each detection forms triads only with pairs of its ``k`` nearest
        neighbours among them (at most ``n_max * k (k - 1) / 2`` triads, local like the index's,
        whose craters pair with their nearest neighbours); 0: all ``C(n_max, 3)`` triads.

    Returns
    -------
    ndarray (T, 3) int
        Rows of ``det_xy``, each triad once (sorted rows of the ``n_max`` largest).
    """
    det_xy = np.asarray(det_xy, float)
    d = np.where(np.all(np.isfinite(det_xy), axis=1), np.asarray(det_d, float), -np.inf)
    top = np.argsort(-d)[:n_max]
    top = top[np.isfinite(d[top])]
    n = len(top)
    if n < 3:
        return np.zeros((0, 3), int)
    if neighbours <= 0 or neighbours + 1 >= n:
        i, j, k = np.array([(a, b, c) for a in range(n) for b in range(a + 1, n)
                            for c in range(b + 1, n)]).T
        return top[np.c_[i, j, k]]
    _, nb = cKDTree(det_xy[top]).query(det_xy[top], neighbours + 1)
    a, b = np.triu_indices(neighbours, 1)
    tri = np.c_[np.repeat(np.arange(n), len(a)), nb[:, 1:][:, a].reshape(-1),
                nb[:, 1:][:, b].reshape(-1)]
    tri = np.unique(np.sort(tri, axis=1), axis=0)
    return top[tri]


def hypothesis_support(det_uv, det_d_px, cat_xyz, cat_d_km, K, R, t, *, width: int,
                       height: int, verify_px: float, size_log_gate: float, tree=None):
    """How many detections a pose puts on catalogue craters, and how many by chance.

    Parameters
    ----------
    det_uv : (D, 2); det_d_px : (D,)
        Detections, ideal pixels.
    cat_xyz : (N, 3) km; cat_d_km : (N,)
        Catalogue craters (a neighbourhood of the view).
    K, R, t
        Intrinsics and the hypothesised ``cam_from_world`` pose.
    width, height : int
    verify_px : float
        A detection supports the pose when a projected crater is this close ...
    size_log_gate : float
        ... and of a size within this in ``|log(D_det / D_pred)|``.
    tree : scipy.spatial.cKDTree, optional
        Of ``det_uv`` (built when not given).

    Returns
    -------
    support : int
        Distinct supporting detections.
    chance : float
        Expected number of coincidences within ``verify_px`` of ``D`` detections and the
        ``V`` visible predictions scattered over the image, ``D V pi verify_px^2 / (W H)``
        (the size gate ignored: an upper bound), the mean of a Poisson count.
    n_visible : int
        Catalogue craters the pose puts in the image (in front, facing the camera).
    """
    det_uv = np.asarray(det_uv, float).reshape(-1, 2)
    tree = cKDTree(det_uv) if tree is None else tree
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    C = -R.T @ t
    uv, z = project_points(K, R, t, cat_xyz)
    vis = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) \
        & (uv[:, 1] < height) & (np.einsum("ij,ij->i", cat_xyz, C - cat_xyz) > 0)
    n_vis = int(vis.sum())
    chance = len(det_uv) * n_vis * np.pi * verify_px**2 / (width * height)
    if n_vis == 0 or len(det_uv) == 0:
        return 0, chance, n_vis
    dist, j = tree.query(uv[vis], distance_upper_bound=verify_px)
    hit = np.isfinite(dist)
    d_pred = np.asarray(cat_d_km, float)[vis][hit] * K[0, 0] / z[vis][hit]
    good = np.abs(np.log(np.asarray(det_d_px, float)[j[hit]] / d_pred)) <= size_log_gate
    return int(len(np.unique(j[hit][good]))), float(chance), n_vis


def identify_lost(
    det_uv, det_d_px, cat_xyz, cat_d_km, K, index: TriadIndex, *, width: int, height: int,
    prior_C, position_sigma_km: float, options: LostOptions | None = None,
    match: MatchOptions | None = None, radius_km: float = R_MOON_KM,
) -> Identification:
    """Identify detections with a poor position prior and no attitude (lost-in-space mode).

    The query runs in passes, the first identified wins: with ``n_det_first`` >= 3 a cheap
    one on that many largest detections, then the nadir model with ``n_det_max``, then the
    tilted cameras of :func:`tilt_hypotheses`. Each pass finds the image triads in the index
    (:func:`triad_hits`), keeps the hits whose sub-camera point lies near the prior
    (:func:`nadir_votes`), verifies the P3P poses of the densest vote cluster
    (:func:`hypothesis_support`) and completes the best by guided matching and a RANSAC
    resection.

    Parameters
    ----------
    det_uv : (D, 2); det_d_px : (D,)
        Detections, ideal pixels.
    cat_xyz : (N, 3); cat_d_km : (N,)
        The catalogue the index was built from (same rows).
    K : (3, 3); width, height : int
    index : TriadIndex
    prior_C : (3,)
        Prior camera centre, km.
    position_sigma_km : float
        Its standard deviation (hundreds of km in this mode).
    options : LostOptions, optional
        The query's settings (default ``LostOptions()``).
    match : MatchOptions, optional
        The final RANSAC / guided matching, as in :func:`identify_tracking` (default
        ``MatchOptions()``).
    radius_km : float, optional
        The Moon's radius (``body.radius_km``).

    Returns
    -------
    Identification
        ``pairs`` index the detections and the rows of ``cat_xyz``; ``info`` names the pass
        that identified (or the nadir pass's diagnostics when none did).
    """
    opt = LostOptions() if options is None else options
    mo = MatchOptions() if match is None else match
    t0 = time.perf_counter()
    det_uv, det_d_px = _checked_detections(det_uv, det_d_px)
    cat_xyz = np.asarray(cat_xyz, float)
    cat_d_km = np.asarray(cat_d_km, float)
    prior_C = np.asarray(prior_C, float)
    passes = []  # (n_det, tilt, azimuth) of each pass; the first identified wins
    if 3 <= opt.n_det_first < min(opt.n_det_max, len(det_uv)):
        passes.append((opt.n_det_first, 0.0, 0.0))
    passes += [(opt.n_det_max, t, a) for t, a in tilt_hypotheses(opt.max_tilt_deg,
                                                                 opt.tilt_step_deg)]
    nadir = None  # what the full nadir pass found: the reason given when every pass fails
    n_tried = 0
    for n_det, t, a in passes:
        n_tried += 1
        out = _lost_pass(det_uv, det_d_px, cat_xyz, cat_d_km, K, index, width=width,
                         height=height, prior_C=prior_C, position_sigma_km=position_sigma_km,
                         n_det=n_det, tilt_deg=t, tilt_azimuth_deg=a, options=opt, match=mo,
                         radius_km=radius_km)
        if len(passes) > 1:
            out.info.update(n_det_pass=n_det, tilt_deg=t, tilt_azimuth_deg=a)
        if out:
            break
        if nadir is None and n_det == opt.n_det_max:
            nadir = out
    else:
        out = nadir
    if len(passes) > 1:
        out.info["n_passes_tried"] = n_tried
        out.time_s = time.perf_counter() - t0
    return out


def _lost_pass(det_uv, det_d_px, cat_xyz, cat_d_km, K, index: TriadIndex, *, width, height,
               prior_C, position_sigma_km, n_det: int, tilt_deg: float,
               tilt_azimuth_deg: float, options: LostOptions, match: MatchOptions,
               radius_km: float) -> Identification:
    """One pass of :func:`identify_lost`: triads of the ``n_det`` largest detections on the
    ground of a camera at the prior altitude tilted by ``tilt_deg`` towards
    ``tilt_azimuth_deg``."""
    t0 = time.perf_counter()
    out = Identification(mode="lost")
    alt = max(np.linalg.norm(prior_C) - radius_km, 30.0)
    half_fov = np.arctan(np.hypot(width, height) / 2 / K[0, 0])
    alt_hi = alt + 3 * position_sigma_km
    alt_lo = max(alt - 3 * position_sigma_km, 10.0)
    reach_km = 3 * position_sigma_km + alt_hi * np.tan(min(half_fov, np.radians(80)))
    up = prior_C / np.linalg.norm(prior_C)
    cos_reach = np.cos(min(reach_km / radius_km, np.pi))
    region = index.center @ up >= cos_reach
    cat_region = np.flatnonzero(cat_xyz @ up >= np.linalg.norm(cat_xyz, axis=1) * cos_reach)
    hits = triad_hits(det_uv, det_d_px, K, index, cat_d_km, alt_km=alt,
                      scale_range=(alt_lo / alt, alt_hi / alt), region=region, n_det=n_det,
                      options=options, tilt_deg=tilt_deg, tilt_azimuth_deg=tilt_azimuth_deg,
                      radius_km=radius_km)
    if hits.reason:
        return _finished(out, t0, hits.reason)
    out.info = {"n_image_triads": hits.n_image_triads, "n_hits": int(len(hits.q)),
                "n_region_triads": int(region.sum())}
    if len(hits.q) == 0:
        return _finished(out, t0, "no triad of detections found in the index")
    near, feat = nadir_votes(hits, index, cat_xyz, up=up, position_sigma_km=position_sigma_km,
                             nadir_tol_km=options.nadir_tol_km, radius_km=radius_km)
    if not near.any():
        return _finished(out, t0, "no triad hit puts the nadir near the prior position")
    support, pose = _verify_hypotheses(
        det_uv, det_d_px, cat_xyz, cat_d_km, K, index, hits.tri_d, hits.q[near],
        hits.e[near], feat[near], cat_region, width=width, height=height, prior_C=prior_C,
        position_sigma_km=position_sigma_km, options=options, match=match,
        radius_km=radius_km, info=out.info)
    if pose is None or support < match.min_inliers:
        return _finished(out, t0, f"no triad hypothesis verified (best support {support})")
    R, t = pose
    est0 = PoseEstimate(R=R, t=t, success=True, method="p3p-triad")
    pairs, est = _refine_with_guided(
        det_uv, det_d_px, cat_xyz, cat_d_km, K, est0, width=width, height=height, match=match,
        size_log_gate=options.size_log_gate,
        max_error_px=max(match.inlier_px, options.verify_px), n_rounds=3)
    if est is est0 or len(pairs) == 0:
        return _finished(out, t0, "guided matching after the triad hypothesis failed")
    if options.verify_px > match.inlier_px:  # the final matches at the tracking threshold
        p2, e2 = _refine_with_guided(
            det_uv, det_d_px, cat_xyz, cat_d_km, K, est, width=width, height=height,
            match=match, size_log_gate=options.size_log_gate, n_rounds=2)
        if e2 is not est and len(p2):
            pairs, est = p2, e2
    out.pairs, out.inlier, out.pose = pairs, est.inliers.copy(), est
    out.n_candidates = int(len(pairs))
    return _finished(out, t0)


@dataclass
class TriadHits:
    """Image triads found in a triad index (:func:`triad_hits`).

    Attributes
    ----------
    tri_d : ndarray (T, 3) int
        Detection rows of each image triad kept, vertices in the index's order.
    ground_km : ndarray (D, 3)
        Every detection on the ground of the assumed camera, ME km (NaN off the sphere).
    plane_km : ndarray (T, 3, 2)
        Each triad's vertices in the tangent plane at its centroid, km.
    q, e : ndarray (H,) int
        Each hit: an image triad (row of ``tri_d``) and an index triad (row of
        ``index.tri``).
    n_image_triads : int
        Image triads compared (``len(tri_d)``).
    reason : str
        Why nothing was compared, when nothing was.
    """

    tri_d: np.ndarray
    ground_km: np.ndarray
    plane_km: np.ndarray
    q: np.ndarray
    e: np.ndarray
    n_image_triads: int = 0
    reason: str = ""


def triad_hits(det_uv, det_d_px, K, index: TriadIndex, cat_d_km, *, alt_km: float,
               scale_range: tuple[float, float], region, n_det: int, options: LostOptions,
               tilt_deg: float = 0.0, tilt_azimuth_deg: float = 0.0,
               radius_km: float = R_MOON_KM) -> TriadHits:
    """The image triads whose similarity invariants, scale and sizes match index triads.

    The detections are put on the ground of a camera at ``alt_km`` (:func:`nadir_ground`,
    any yaw), their triads (:func:`image_triads` of the ``n_det`` largest, with
    ``options.neighbours``) looked up in ``index`` within ``options.ratio_tol``; a hit is
    kept when the index triad's scale over the image triad's lies in ``0.7 lo .. 1.3 hi``
    (``scale_range``: the true over the assumed ground scale the prior's altitude range
    allows) and every vertex's ``log(diameter / longest side)`` agrees within
    ``options.size_log_tol``.

    Parameters
    ----------
    det_uv : (D, 2); det_d_px : (D,)
        Detections, ideal pixels.
    K : (3, 3)
    index : TriadIndex
    cat_d_km : (N,)
        Diameters of the catalogue the index was built from, km.
    alt_km : float
        The assumed altitude.
    scale_range : (float, float)
        ``(lo, hi)``, true over assumed ground scale.
    region : (len(index),) bool
        Index triads near the prior (the lookup's subset).
    n_det : int
    options : LostOptions
    tilt_deg, tilt_azimuth_deg : float, optional
        The assumed camera's tilt (:func:`nadir_ground`).
    radius_km : float, optional

    Returns
    -------
    TriadHits
    """
    p = index.params
    f = K[0, 0]
    g_km, rng_km = nadir_ground(det_uv, K, alt_km, tilt_deg=tilt_deg,
                                tilt_azimuth_deg=tilt_azimuth_deg, radius_km=radius_km)
    det_d_km = det_d_px * rng_km / f
    tri_d = image_triads(g_km, det_d_px, n_det, neighbours=options.neighbours)
    none = np.zeros(0, int)
    if len(tri_d) == 0 or not np.any(region):
        why = "fewer than 3 detections" if len(tri_d) == 0 else "no index triads near prior"
        return TriadHits(tri_d, g_km, np.zeros((0, 3, 2)), none, none, reason=why)
    pg = tangent_plane_many(g_km[tri_d], g_km[tri_d].mean(axis=1))
    order, ratios, orient, gap = triad_invariants(pg)
    tri_d = np.take_along_axis(tri_d, order, axis=1)
    pg = np.take_along_axis(pg, order[:, :, None], axis=1)
    side_g = np.max(np.linalg.norm(pg - np.roll(pg, 1, axis=1), axis=2), axis=1)
    s_lo, s_hi = scale_range
    ok = (gap >= p.min_ratio_gap) & (side_g * s_lo <= p.side_max_km) \
        & (side_g * s_hi >= p.side_min_km) & np.all(np.isfinite(pg), axis=(1, 2))
    tri_d, ratios, orient, side_g, pg = tri_d[ok], ratios[ok], orient[ok], side_g[ok], pg[ok]
    q, e = index.lookup(ratios, orient, subset=region, tol=options.ratio_tol)
    # scale and size consistency
    scale = index.side_km[e] / side_g[q]
    ok = (scale >= 0.7 * s_lo) & (scale <= 1.3 * s_hi)
    q, e = q[ok], e[ok]
    dd = np.log(np.maximum(det_d_km[tri_d[q]], 1e-6) / side_g[q, None])
    dc = np.log(np.asarray(cat_d_km, float)[index.tri[e]] / index.side_km[e, None])
    ok = np.all(np.abs(dd - dc) <= options.size_log_tol, axis=1)
    return TriadHits(tri_d, g_km, pg, q[ok], e[ok], n_image_triads=int(len(tri_d)))


def nadir_votes(hits: TriadHits, index: TriadIndex, cat_xyz, *, up, position_sigma_km: float,
                nadir_tol_km: float,
                radius_km: float = R_MOON_KM) -> tuple[np.ndarray, np.ndarray]:
    """Where each triad hit puts the sub-camera point, and which hits put it near the prior.

    Each hit's similarity (image triad's tangent plane onto the catalogue triad's) maps the
    image's nadir, the ground point below the assumed camera, onto the catalogue; true hits
    agree to a few km, false ones scatter.

    Parameters
    ----------
    hits : TriadHits
    index : TriadIndex
    cat_xyz : (N, 3)
        The catalogue the index was built from, ME km.
    up : (3,)
        Unit vector of the prior camera centre.
    position_sigma_km : float
        The prior's sigma: a nadir within ``3 sigma + nadir_tol_km`` of the prior's
        sub-camera point is near it.
    nadir_tol_km : float
    radius_km : float, optional

    Returns
    -------
    near : ndarray (H,) bool
        Hits whose nadir lies near the prior's.
    feature : ndarray (H, 6)
        Each hit's vote ``(nadir km, 100 log scale, 60 cos rotation, 60 sin rotation)``:
        true hits share all three, so they cluster within ``nadir_tol_km`` in it.
    """
    q, e = hits.q, hits.e
    pg, g_km, tri_d = hits.plane_km, hits.ground_km, hits.tri_d
    ci = index.tri[e]
    cen = cat_xyz[ci].mean(axis=1)
    p2 = tangent_plane_many(cat_xyz[ci], cen)
    zi = pg[q, :, 0] + 1j * pg[q, :, 1]
    zc = p2[:, :, 0] + 1j * p2[:, :, 1]
    m = (zc[:, 1] - zc[:, 0]) / (zi[:, 1] - zi[:, 0])
    g0 = np.array([[radius_km, 0.0, 0.0]])
    n_img = tangent_plane_many(np.repeat(g0[None], len(q), 0),
                               g_km[tri_d[q]].mean(axis=1))[:, 0]
    zn = m * (n_img[:, 0] + 1j * n_img[:, 1] - zi[:, 0]) + zc[:, 0]
    cu = cen / np.linalg.norm(cen, axis=1, keepdims=True)
    ee = np.cross(np.array([0.0, 0.0, 1.0]), cu)
    ee /= np.maximum(np.linalg.norm(ee, axis=1, keepdims=True), 1e-12)
    nn = np.cross(cu, ee)
    nadir = cu * radius_km + zn.real[:, None] * ee - zn.imag[:, None] * nn
    near = np.linalg.norm(nadir - up * radius_km, axis=1) <= 3 * position_sigma_km + nadir_tol_km
    ang = np.angle(m)
    feat = np.c_[nadir, 100.0 * np.log(np.abs(m)), 60.0 * np.cos(ang), 60.0 * np.sin(ang)]
    return near, feat


def _verify_hypotheses(det_uv, det_d_px, cat_xyz, cat_d_km, K, index: TriadIndex, tri_d, q, e,
                       feat, cat_region, *, width, height, prior_C, position_sigma_km,
                       options: LostOptions, match: MatchOptions, radius_km: float,
                       info: dict):
    """The best verified P3P pose of the triad hits ``(q, e)`` with vote features ``feat``.

    The densest vote cluster first; when none of its hypotheses reaches the acceptance
    support, the next densest (a false cluster can outvote the true one where the catalogue
    is dense), up to ``max_clusters``. Within a cluster, hypotheses are ranked by the votes
    of their (detection, catalogue) pairs; a pose counts when it lies near the prior, above
    the surface, and its support beats chance by 5 sigma (:func:`hypothesis_support`).
    Fills ``info`` with the votes and counts.

    Returns
    -------
    support : int
        The best verified support (0: none).
    pose : (R, t) or None
    """
    import cv2  # local: only this mode uses the P3P solver directly

    nadir_tol_km = options.nadir_tol_km
    dens = cKDTree(feat).query_ball_point(feat, nadir_tol_km, return_length=True)
    tree = cKDTree(det_uv)
    Xr = cat_xyz[cat_region]
    best = (0, None)
    need = max(match.min_inliers, int(np.ceil(options.accept_fraction
                                              * min(len(det_uv), len(cat_region)))))
    Kc = np.ascontiguousarray(K, dtype=np.float64)
    n_tried = 0
    rng = np.random.default_rng(match.seed)
    q_all, e_all = q, e
    free = np.ones(len(q_all), bool)
    for n_cluster in range(max(1, int(options.max_clusters))):
        if not free.any() or n_tried >= options.max_hypotheses:
            break
        best_h = int(np.argmax(np.where(free, dens, -1)))
        if n_cluster and dens[best_h] < 3:
            break
        keep = free & (np.linalg.norm(feat - feat[best_h], axis=1) <= 2 * nadir_tol_km)
        free &= ~keep
        q, e = q_all[keep], e_all[keep]
        if n_cluster == 0:
            info["nadir_votes"] = int(dens[best_h])
            info["n_voted_hits"] = int(len(q))
        # votes on (detection, catalogue) pairs; hypotheses ranked by the votes of their pairs
        pd = tri_d[q].reshape(-1)
        pc = index.tri[e].reshape(-1).astype(np.int64)
        code = pd.astype(np.int64) * (len(cat_xyz) + 1) + pc
        uniq, inv, cnt = np.unique(code, return_inverse=True, return_counts=True)
        score = cnt[inv].reshape(-1, 3).sum(axis=1)
        rank = np.lexsort((rng.uniform(size=len(score)), -score))
        for h in rank[:options.max_hypotheses - n_tried]:
            n_tried += 1
            di, ci = tri_d[q[h]], index.tri[e[h]]
            o = cat_xyz[ci].mean(axis=0)
            n_sol, rvecs, tvecs = cv2.solveP3P(np.ascontiguousarray(cat_xyz[ci] - o),
                                               np.ascontiguousarray(det_uv[di]), Kc, None,
                                               flags=cv2.SOLVEPNP_P3P)
            for s in range(int(n_sol)):
                R = cv2.Rodrigues(rvecs[s])[0]
                t = tvecs[s].reshape(3) - R @ o
                C = -R.T @ t
                if np.linalg.norm(C - prior_C) > 4 * position_sigma_km + 1.0 or \
                        np.linalg.norm(C) <= radius_km:
                    continue
                support, lam, n_vis = hypothesis_support(
                    det_uv, det_d_px, Xr, cat_d_km[cat_region], K, R, t, width=width,
                    height=height, verify_px=options.verify_px,
                    size_log_gate=options.size_log_gate, tree=tree)
                # a dense field meets the predictions of a wrong pose tens of times by chance
                # (measured: support 22 against lam ~ 47, a fix 296 km off): 5 sigma above it
                if n_vis < match.min_inliers or support < lam + 5.0 * np.sqrt(lam):
                    continue
                if support > best[0]:
                    best = (support, (R, t))
            if best[0] >= need:
                break
        info["n_clusters_tried"] = n_cluster + 1
        if best[0] >= need:
            break
    info.update({"n_hypotheses_tried": n_tried, "best_support": int(best[0])})
    return best
