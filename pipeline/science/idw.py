"""Inverse-distance-weighted heights from reference objects (the seed's WAP, eq. 10-12).

The seed (Andreev & Nefedyev 2020, section 6, "HeightsComparison") estimates the height of a
point O_0 from the N reference objects O_i found in a cube or a sphere of radius r around it::

    H(O_0) = sum_i P_i H(O_i),     P_i = D_i0^-p / sum_j D_j0^-p,     sum_i P_i = 1,

with D_i0 the distance between the objects and the power p chosen to minimise the RMS error.
Here p is chosen by leave-one-out cross-validation over the reference objects of the selection
(:func:`choose_p_loo`): each reference height is predicted from the others and the p with the
least RMS of those prediction errors wins.

Distances are 3-D chords in the ME frame (km) between points on the reference sphere
(heights do not enter the distances: the height of the unknown point is what is sought).
A reference object at zero distance takes all the weight (its height is returned exactly).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from pipeline.geometry.selenography import R_MOON_KM

__all__ = [
    "IdwEstimate",
    "PChoice",
    "DEFAULT_P_GRID",
    "MAX_POWERS",
    "power_grid",
    "select_reference",
    "idw_weights",
    "idw_height",
    "loo_rms",
    "choose_p_loo",
    "radius_units_to_km",
]

#: Default powers tried by :func:`choose_p_loo`.
DEFAULT_P_GRID = np.round(np.arange(0.5, 6.01, 0.25), 2)
#: Most powers :func:`power_grid` makes (each is one leave-one-out pass per point).
MAX_POWERS = 10_000


def power_grid(p_min: float, p_max: float, p_step: float, *,
               max_powers: int = MAX_POWERS) -> np.ndarray:
    """The powers ``p_min, p_min + p_step, ..., p_max`` for :func:`choose_p_loo`.

    Parameters
    ----------
    p_min, p_max : float
        First and last power, ``0 <= p_min <= p_max``, finite.
    p_step : float
        Step, > 0.
    max_powers : int, optional
        Most powers the grid may hold.

    Returns
    -------
    ndarray, shape (K,)
        The powers, rounded to 1e-6 (so 0.1 steps give 0.3, not 0.30000000000000004).

    Raises
    ------
    ValueError
        When the limits are out of order or not finite, the step is not positive, or the
        grid would hold more than ``max_powers`` powers.
    """
    a, b, c = float(p_min), float(p_max), float(p_step)
    if not (0 <= a <= b < np.inf and 0 < c < np.inf):
        raise ValueError(f"the powers need 0 <= start <= stop (finite) and step > 0, got "
                         f"{a:g}:{b:g}:{c:g}")
    n = int(np.floor((b - a) / c + 0.5)) + 1
    if n > max_powers:
        raise ValueError(f"{a:g}:{b:g}:{c:g} makes {n} powers, over {max_powers}")
    return np.round(np.arange(a, b + c / 2, c), 6)


class IdwEstimate(NamedTuple):
    """Result of :func:`idw_height` for M points.

    Attributes
    ----------
    h_km : ndarray, shape (M,)
        Weighted height (NaN where no reference object was selected).
    sigma_km : ndarray, shape (M,)
        Weighted standard deviation of the reference heights about the estimate,
        ``sqrt(sum_i P_i (H_i - H)^2)``: the spread the estimate averages over.
    n_ref : ndarray of int, shape (M,)
        Number of reference objects used per point.
    """

    h_km: np.ndarray
    sigma_km: np.ndarray
    n_ref: np.ndarray


class PChoice(NamedTuple):
    """Result of :func:`choose_p_loo`.

    Attributes
    ----------
    p : float
        The chosen power (NaN when fewer than 2 reference objects exist).
    rms_km : float
        Leave-one-out RMS height error at ``p``.
    p_grid : ndarray, shape (K,)
        The powers tried.
    rms_grid_km : ndarray, shape (K,)
        Leave-one-out RMS for each power.
    """

    p: float
    rms_km: float
    p_grid: np.ndarray
    rms_grid_km: np.ndarray


def _xyz(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    return arr


def select_reference(point_xyz, ref_xyz, *, radius_km: float, shape: str = "sphere"):
    """Indices of the reference objects inside a sphere or an axis-aligned cube.

    Parameters
    ----------
    point_xyz : array_like, shape (3,)
        Centre of the selection, ME km.
    ref_xyz : array_like, shape (N, 3)
        Reference objects, ME km.
    radius_km : float
        Sphere radius or cube half-side, km (the seed gives it in units of R: multiply by
        :data:`pipeline.geometry.selenography.R_MOON_KM`).
    shape : {"sphere", "cube"}
        Selection volume; the cube is aligned with the ME axes.

    Returns
    -------
    ndarray of int, shape (K,)
        Indices into ``ref_xyz``, sorted by distance from the point.
    """
    p = _xyz(point_xyz, "point_xyz")
    if p.shape[0] != 1:
        raise ValueError("point_xyz must be a single point (3,)")
    r = _xyz(ref_xyz, "ref_xyz")
    if not radius_km > 0:
        raise ValueError(f"radius_km must be > 0, got {radius_km}")
    d = r - p
    if shape == "sphere":
        inside = np.einsum("ij,ij->i", d, d) <= radius_km**2
    elif shape == "cube":
        inside = np.all(np.abs(d) <= radius_km, axis=1)
    else:
        raise ValueError(f"shape must be 'sphere' or 'cube', got {shape!r}")
    idx = np.flatnonzero(inside)
    dist = np.linalg.norm(d[idx], axis=1)
    return idx[np.argsort(dist, kind="stable")]


def idw_weights(dist_km, *, p) -> np.ndarray:
    """Normalised inverse-distance weights (seed eq. 11-12) along the last axis.

    Parameters
    ----------
    dist_km : array_like, shape (..., N)
        Distances to the N reference objects, km (>= 0; ``inf`` marks an unused slot).
    p : float or array_like, shape (K,)
        Power, >= 0; several powers give the weights for each of them at once.

    Returns
    -------
    ndarray, shape (..., N), or (K, ..., N) for K powers
        ``D^-p / sum D^-p``, summing to 1 over the last axis; where some distance is 0 the
        zero-distance objects share the whole weight equally. Rows with no finite distance
        are NaN.
    """
    d = np.asarray(dist_km, dtype=float)
    if np.any(d < 0):
        raise ValueError("distances must be >= 0")
    q = np.asarray(p, dtype=float)
    if q.ndim > 1 or q.size == 0 or not np.all(q >= 0):
        raise ValueError(f"p must be a power >= 0 or a 1-D array of them, got {p}")
    many = q.ndim == 1
    zero = d == 0
    has_zero = zero.any(axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # scale by the nearest distance first so that large p cannot overflow
        scaled = d / np.min(np.where(zero, np.inf, d), axis=-1, keepdims=True)
        # one leading axis per power; each power is applied as a scalar, so that K powers
        # give exactly the weights of K calls (NumPy's scalar fast paths, e.g. 1/x for
        # p = 1, differ from an array exponent in the last bit)
        raw = np.empty((q.size,) + d.shape)
        for k, qk in enumerate(q.ravel().tolist()):
            raw[k] = scaled ** (-qk)
        raw = np.where(np.isfinite(d), raw, 0.0)
        raw = np.where(has_zero, zero.astype(float), raw)
        s = raw.sum(axis=-1, keepdims=True)
        w = raw / s
    return w if many else w[0]


def idw_height(points_xyz, ref_xyz, ref_h, *, p: float, radius_km: float | None = None,
               shape: str = "sphere", exclude_self: bool = False) -> IdwEstimate:
    """IDW height at each point from the reference objects around it (seed eq. 10).

    Parameters
    ----------
    points_xyz : array_like, shape (M, 3)
        Points whose height is sought, ME km (on the sphere or not: only distances matter).
    ref_xyz : array_like, shape (N, 3)
        Reference objects, ME km.
    ref_h : array_like, shape (N,)
        Heights of the reference objects, km above the reference sphere. NaN heights are ignored.
    p : float
        Power of the inverse distance.
    radius_km : float, optional
        Use only the objects within this sphere radius / cube half-side (km) of each point;
        default: all of them.
    shape : {"sphere", "cube"}
        Selection volume when ``radius_km`` is given.
    exclude_self : bool
        Ignore reference objects at zero distance (for leave-one-out on the references
        themselves).

    Returns
    -------
    IdwEstimate
        Heights, weighted spreads and counts, each (M,).
    """
    pts = _xyz(points_xyz, "points_xyz")
    ref = _xyz(ref_xyz, "ref_xyz")
    h = np.asarray(ref_h, dtype=float)
    if h.shape != (ref.shape[0],):
        raise ValueError(f"ref_h must have shape ({ref.shape[0]},), got {h.shape}")
    if shape not in ("sphere", "cube"):
        raise ValueError(f"shape must be 'sphere' or 'cube', got {shape!r}")
    m = pts.shape[0]
    out_h = np.full(m, np.nan)
    out_s = np.full(m, np.nan)
    out_n = np.zeros(m, dtype=int)
    table = _neighbours(pts, ref, h, radius_km=radius_km, shape=shape,
                        exclude_self=exclude_self)
    if table is None:
        return IdwEstimate(out_h, out_s, out_n)
    good, n, d_good, hg = table
    w = idw_weights(d_good, p=p)
    est = np.sum(w * hg, axis=1)
    spread = np.sqrt(np.sum(w * (hg - est[:, None]) ** 2, axis=1))
    out_h[good], out_s[good], out_n[good] = est, spread, n[good]
    return IdwEstimate(out_h, out_s, out_n)


def _neighbours(pts, ref, h, *, radius_km, shape, exclude_self):
    """The part of :func:`idw_height` that does not depend on the power: for the points
    with any reference object, ``(good (M,) bool, n (M,) int, dist (G, K) km with inf for
    unused slots, heights (G, K) with 0 there)``; None when no point has one."""
    ok = np.isfinite(h) & np.all(np.isfinite(ref), axis=1)
    ref, h = ref[ok], h[ok]
    m = pts.shape[0]
    if ref.shape[0] == 0:
        return None
    if radius_km is None:
        dist = np.linalg.norm(pts[:, None, :] - ref[None, :, :], axis=2)  # (M, N)
        mask = np.ones_like(dist, dtype=bool)
    else:
        tree = cKDTree(ref)
        # the cube's circumscribed sphere, then the exact test
        r_query = radius_km * (np.sqrt(3.0) if shape == "cube" else 1.0)
        lists = tree.query_ball_point(pts, r_query)
        width = max((len(x) for x in lists), default=0)
        if width == 0:
            return None
        idx = np.zeros((m, width), dtype=int)
        mask = np.zeros((m, width), dtype=bool)
        for i, lst in enumerate(lists):
            idx[i, : len(lst)] = lst
            mask[i, : len(lst)] = True
        diff = ref[idx] - pts[:, None, :]
        if shape == "cube":
            mask &= np.all(np.abs(diff) <= radius_km, axis=2)
        dist = np.linalg.norm(diff, axis=2)
        h = h[idx]
    if exclude_self:
        mask &= dist > 0
    hh = np.broadcast_to(h, dist.shape) if h.ndim == 1 else h
    dist = np.where(mask, dist, np.inf)
    n = mask.sum(axis=1)
    good = n > 0
    return good, n, dist[good], np.where(mask[good], hh[good], 0.0)


def loo_rms(ref_xyz, ref_h, *, p: float) -> float:
    """Leave-one-out RMS of IDW within one set of reference objects.

    Parameters
    ----------
    ref_xyz : array_like, shape (N, 3)
        Reference objects, ME km (N >= 2).
    ref_h : array_like, shape (N,)
        Their heights, km.
    p : float
        Power.

    Returns
    -------
    float
        ``sqrt(mean_i (H_i - H_hat_{-i})^2)``, km, where ``H_hat_{-i}`` is the IDW estimate
        at object i from all the others (objects coinciding with i are left out too).
    """
    return float(_loo_rms_curve(ref_xyz, ref_h, np.array([p], dtype=float))[0])


#: Most weights :func:`_loo_rms_curve` holds at once (powers x pairs; 32 MB of float64).
_CURVE_BLOCK = 4_000_000


def _loo_rms_curve(ref_xyz, ref_h, powers: np.ndarray) -> np.ndarray:
    """:func:`loo_rms` for each of ``powers`` (K,), km: the table of neighbours
    (:func:`_neighbours`) is built once, and the weights of many powers are computed in one
    call (:func:`idw_weights` with an array of powers, the same values as one at a time)."""
    ref = _xyz(ref_xyz, "ref_xyz")
    h = np.asarray(ref_h, dtype=float)
    if h.shape != (ref.shape[0],):
        raise ValueError(f"ref_h must have shape ({ref.shape[0]},), got {h.shape}")
    out = np.full(len(powers), np.nan)
    if ref.shape[0] < 2:
        return out
    table = _neighbours(ref, ref, h, radius_km=None, shape="sphere", exclude_self=True)
    if table is None:
        return out
    good, _, d_good, hg = table
    # all powers at once, in chunks of at most _CURVE_BLOCK weights
    step = max(1, _CURVE_BLOCK // max(d_good.size, 1))
    for k0 in range(0, len(powers), step):
        est = np.full((min(step, len(powers) - k0), ref.shape[0]), np.nan)
        est[:, good] = np.sum(idw_weights(d_good, p=powers[k0:k0 + step]) * hg, axis=-1)
        err = h - est
        ok = np.isfinite(err)
        if ok.all():  # one mean per row: the same sums as one power at a time
            out[k0:k0 + len(err)] = np.sqrt(np.mean(err**2, axis=1))
            continue
        for k, (e, m) in enumerate(zip(err, ok, strict=True), start=k0):
            if m.any():
                out[k] = np.sqrt(np.mean(e[m] ** 2))
    return out


def choose_p_loo(ref_xyz, ref_h, *, p_grid=DEFAULT_P_GRID) -> PChoice:
    """Choose the IDW power by leave-one-out RMS over a grid of powers.

    Parameters
    ----------
    ref_xyz : array_like, shape (N, 3)
        Reference objects of one selection, ME km.
    ref_h : array_like, shape (N,)
        Their heights, km.
    p_grid : array_like, shape (K,)
        Powers to try (default 0.5..6 step 0.25).

    Returns
    -------
    PChoice
        The power with the least leave-one-out RMS (the smallest such power on ties), that
        RMS, and the whole curve.
    """
    grid = np.asarray(p_grid, dtype=float).ravel()
    if grid.size == 0 or np.any(grid < 0):
        raise ValueError("p_grid must be a non-empty array of powers >= 0")
    rms = _loo_rms_curve(ref_xyz, ref_h, grid)
    if not np.any(np.isfinite(rms)):
        return PChoice(float("nan"), float("nan"), grid, rms)
    k = int(np.nanargmin(rms))
    return PChoice(float(grid[k]), float(rms[k]), grid, rms)


def radius_units_to_km(radius_r: float, *, unit_radius_km: float = R_MOON_KM) -> float:
    """Convert a selection radius given in units of the Moon radius to km."""
    return float(radius_r) * unit_radius_km
