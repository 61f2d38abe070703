"""Regional position offsets of a crater catalogue, by kernel regression on the sphere.

A source catalogue's centres can be off by a few hundred metres over a region (the LROC
5-20 km catalogue lies 0.3 km west of the IAU gazetteer and of Salamuniccar over
120-180 E and nowhere else: ``docs/catalogue.md``). Given the craters that this catalogue
shares with reference catalogues, and the offset of each reference position from this
catalogue's (km east and north along the surface), :func:`fit_offset_field` estimates the
field of that offset, each axis on its own:

* each shared crater is an observation ``y_i`` km with standard deviation ``sigma_i`` (its
  two catalogues' position noise), weight ``w_i = 1 / sigma_i**2``;
* the field is an optional global mean ``m`` (the weighted mean of the observations) plus
  the Nadaraya-Watson mean of what is left, with a Gaussian kernel in the central angle,
  shrunk towards zero by a prior standard deviation ``tau``::

      f(x) = m + sum_i K_i w_i (y_i - m) / (sum_i K_i w_i + 1 / tau**2),
      K_i = exp(-theta_i**2 / (2 l**2)),

  with the approximate standard error ``(sum_i K_i w_i + 1 / tau**2) ** -0.5``;
* the mean (with or without), the length scale ``l`` and ``tau`` (``tau = 0``: no regional
  part) are chosen by leave-one-out cross-validation: the weighted squared error of each
  observation predicted without itself (and without the observations of its group: one
  crater seen by several reference sources shares this catalogue's error). The mean, and
  the regional part, are kept only when they lower that loss by more than one standard error
  of the paired difference, so with no structure in the offsets the choice is "no field";
* observations whose leave-one-out residual fails the chi-square test at ``clip_alpha``
  (two degrees of freedom, both axes) are dropped and the choice is made again (mismatched
  craters).

:func:`east_north_km` gives the offsets in the local east/north frame and
:func:`shift_latlon` applies a field to positions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from pipeline.core.chisquare import chi2_isf
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz

__all__ = [
    "LENGTH_SCALES_DEG",
    "PRIOR_SDS_KM",
    "OffsetField",
    "east_north_km",
    "shift_latlon",
    "fit_offset_field",
]

#: Kernel length scales tried by the cross-validation, deg (1 deg = 30 km).
LENGTH_SCALES_DEG: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0, 16.0)
#: Prior standard deviations of the field tried by the cross-validation, km (0: no field).
PRIOR_SDS_KM: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.4, 0.8)
#: The kernel is cut at this many length scales (its weight there is exp(-4.5) = 0.011).
_CUTOFF = 3.0


def east_north_km(lat_deg, lon_deg, lat2_deg, lon2_deg, *, radius_km: float = R_MOON_KM):
    """Offset of points 2 from points 1 along the surface, km east and north.

    Parameters
    ----------
    lat_deg, lon_deg : array_like, shape (N,)
        Points 1 (planetocentric, deg).
    lat2_deg, lon2_deg : array_like, shape (N,)
        Points 2, deg.
    radius_km : float, optional
        Sphere radius.

    Returns
    -------
    ndarray, shape (N, 2)
        East and north offsets, km (small-offset approximation at point 1's latitude).
    """
    lat, lon, lat2, lon2 = (np.asarray(a, dtype=float) for a in (lat_deg, lon_deg, lat2_deg,
                                                                  lon2_deg))
    if not lat.shape == lon.shape == lat2.shape == lon2.shape or lat.ndim != 1:
        raise ValueError("the four coordinate arrays must be 1-D of one length")
    dlon = (lon2 - lon + 180.0) % 360.0 - 180.0
    return radius_km * np.column_stack([np.radians(dlon) * np.cos(np.radians(lat)),
                                        np.radians(lat2 - lat)])


def shift_latlon(lat_deg, lon_deg, east_north, *, radius_km: float = R_MOON_KM):
    """Move points by offsets along the surface.

    Parameters
    ----------
    lat_deg, lon_deg : array_like, shape (N,)
        Points, deg.
    east_north : array_like, shape (N, 2)
        Offsets, km east and north.
    radius_km : float, optional
        Sphere radius.

    Returns
    -------
    lat_deg, lon_deg : ndarray, shape (N,)
        The moved points (longitude in [-180, 180)).
    """
    lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
    en = np.asarray(east_north, dtype=float)
    if lat.ndim != 1 or lon.shape != lat.shape or en.shape != (lat.size, 2):
        raise ValueError(f"need (N,), (N,), (N, 2); got {lat.shape}, {lon.shape}, {en.shape}")
    lat2 = lat + np.degrees(en[:, 1] / radius_km)
    lon2 = lon + np.degrees(en[:, 0] / (radius_km * np.cos(np.radians(lat))))
    return lat2, (lon2 + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class OffsetField:
    """A fitted regional offset field (see the module docstring); call it at positions.

    Attributes
    ----------
    mean_km, length_scale_deg, prior_sd_km : tuple of float, (east, north)
        Per axis: the global mean (0 when left out), the kernel length scale and the prior
        standard deviation of the regional part (0: none).
    n_obs, n_clipped : int
        Observations given, and dropped as outliers.
    cv : list of dict
        Per axis, mean (with or without), length scale and prior SD: the leave-one-out score
        (mean weighted squared error per observation; 1 for a perfect model).
    loo_score, loo_score_no_field : tuple of float or None, (east, north)
        That score of the chosen model, and of no field at all (None without observations).
    """

    mean_km: tuple
    length_scale_deg: tuple
    prior_sd_km: tuple
    n_obs: int
    n_clipped: int
    cv: list = field(repr=False)
    loo_score: tuple
    loo_score_no_field: tuple
    _u: np.ndarray = field(repr=False)
    _r: np.ndarray = field(repr=False)
    _w: np.ndarray = field(repr=False)

    @property
    def is_zero(self) -> bool:
        """True when the field is zero everywhere (no mean, no regional part)."""
        return all(m == 0.0 for m in self.mean_km) and all(t == 0.0 for t in self.prior_sd_km)

    def __call__(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """The field at positions.

        Parameters
        ----------
        lat_deg, lon_deg : array_like, shape (M,)
            Positions, deg.

        Returns
        -------
        offset_km : ndarray, shape (M, 2)
            East and north offset, km.
        se_km : ndarray, shape (M, 2)
            Approximate standard error of the regional part, km (its prior SD far from any
            observation; 0 on an axis without one).
        """
        lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
        if lat.ndim != 1 or lon.shape != lat.shape:
            raise ValueError("lat_deg and lon_deg must be 1-D of one length")
        off = np.tile(np.asarray(self.mean_km, dtype=float), (lat.size, 1))
        se = np.zeros((lat.size, 2))
        if lat.size == 0:
            return off, se
        tree_q = tree_o = None
        for a in range(2):
            if self.prior_sd_km[a] == 0.0:
                continue
            if tree_q is None:
                tree_q = cKDTree(latlon_to_xyz(lat, lon, radius_km=1.0))
                tree_o = cKDTree(self._u)
            kern = _kernel(tree_q, tree_o, np.radians(self.length_scale_deg[a]))
            s, wsum = _sums(kern, lat.size, self._w * self._r[:, a], self._w)
            den = wsum + 1.0 / self.prior_sd_km[a] ** 2
            off[:, a] += s / den
            se[:, a] = 1.0 / np.sqrt(den)
        return off, se


def _kernel(tree_q, tree_o, length_rad):
    """Sparse kernel between two trees' points: (row, col, K) within the cutoff."""
    chord = 2.0 * np.sin(min(_CUTOFF * length_rad, np.pi) / 2.0)
    sdm = tree_q.sparse_distance_matrix(tree_o, chord, output_type="coo_matrix")
    theta = 2.0 * np.arcsin(np.clip(sdm.data / 2.0, 0.0, 1.0))
    return sdm.row, sdm.col, np.exp(-0.5 * (theta / length_rad) ** 2)


def _sums(kern, m, wy, w):
    """Kernel sums at the m query points: (sum K w y, sum K w), each (m,)."""
    row, col, k = kern
    return (np.bincount(row, weights=k * wy[col], minlength=m),
            np.bincount(row, weights=k * w[col], minlength=m))


def _choose_axis(kernels, y, w, taus, groups):
    """Cross-validated model of one axis: (chosen dict with its LOO predictions, cv rows).

    ``kernels``: length scale (deg) -> sparse kernel of the observations with themselves;
    ``groups`` (N,) int: observations of one group (one crater, at one position) are left out
    together.
    The global mean is kept when it lowers the leave-one-out loss by more than one standard
    error of the paired difference, and the regional part (the best length scale and prior
    SD) likewise against the best model without one: no structure is read into noise."""
    n = y.size
    big_w = w.sum()
    mean = float(np.sum(w * y) / big_w)
    g_w = np.bincount(groups, weights=w)[groups]  # the group's own weight and sum
    g_wy = np.bincount(groups, weights=w * y)[groups]
    # the mean without observation i's group (0 where it is the only one)
    rest = big_w - g_w
    mean_loo = np.where(rest > 0, (mean * big_w - g_wy) / np.where(rest > 0, rest, 1.0), 0.0)
    rows, models = [], []
    for use_mean in (False, True):
        m_full = mean if use_mean else 0.0
        m_loo = mean_loo if use_mean else np.zeros(n)
        r = y - m_full
        for ell, kern in kernels.items():
            s, wsum = _sums(kern, n, w * r, w)
            # without the group (at the same position, K = 1)
            s_o, w_o = s - (g_wy - g_w * m_full), wsum - g_w
            for tau in taus:
                if tau == 0.0 and ell != next(iter(kernels)):
                    continue  # without a regional part the length scale does not matter
                pred = m_loo + (0.0 if tau == 0.0 else s_o / (w_o + 1.0 / tau ** 2))
                loss = w * (y - pred) ** 2
                rows.append({"mean": use_mean, "length_scale_deg": float(ell),
                             "prior_sd_km": float(tau), "loo_score": float(loss.mean())})
                models.append({**rows[-1], "mean_km": m_full, "pred": pred, "loss": loss})

    def better(a, b):
        """a predicts better than b by more than one standard error."""
        d = b["loss"] - a["loss"]
        return d.mean() > (d.std() / np.sqrt(n) if n > 1 else np.inf)

    plain = [m for m in models if m["prior_sd_km"] == 0.0]
    simple = plain[1] if len(plain) > 1 and better(plain[1], plain[0]) else plain[0]
    regional = [m for m in models if m["prior_sd_km"] > 0.0]
    best = min(regional, key=lambda m: m["loo_score"]) if regional else None
    chosen = best if best is not None and better(best, simple) else simple
    return chosen, rows


def _plain_score(rows):
    """The leave-one-out score of "no mean, no regional part" among an axis' cv rows."""
    return next((r["loo_score"] for r in rows if not r["mean"] and r["prior_sd_km"] == 0.0),
                None)


def fit_offset_field(lat_deg, lon_deg, offset_km, sigma_km, *, groups=None,
                     length_scales_deg=LENGTH_SCALES_DEG, prior_sds_km=PRIOR_SDS_KM,
                     clip_alpha: float = 1e-3) -> OffsetField:
    """Fit the regional offset field of a catalogue from its shared craters.

    Parameters
    ----------
    lat_deg, lon_deg : array_like, shape (N,)
        Positions of the shared craters in this catalogue, deg.
    offset_km : array_like, shape (N, 2)
        Reference position minus this catalogue's, km east and north
        (:func:`east_north_km`).
    sigma_km : array_like, shape (N,)
        Standard deviation of each offset per axis, km (> 0).
    groups : array_like of int, shape (N,), optional
        Observations that share this catalogue's error (one crater against several reference
        sources, at one position) carry one label and are left out together by the
        cross-validation. Default: each its own.
    length_scales_deg, prior_sds_km : sequence of float, optional
        The candidates of the cross-validation (see the module docstring); ``prior_sds_km``
        should hold 0 (no regional part).
    clip_alpha : float, optional
        Significance of the chi-square test (2 dof) that drops an observation.

    Returns
    -------
    OffsetField
    """
    lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
    y, sig = np.asarray(offset_km, dtype=float), np.asarray(sigma_km, dtype=float)
    n = lat.size
    if lat.shape != (n,) or lon.shape != (n,) or y.shape != (n, 2) or sig.shape != (n,):
        raise ValueError(f"need (N,), (N,), (N, 2), (N,); got {lat.shape}, {lon.shape}, "
                         f"{y.shape}, {sig.shape}")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(sig)) and np.all(sig > 0)):
        raise ValueError("offset_km must be finite and sigma_km finite and positive")
    if not (len(length_scales_deg) and len(prior_sds_km) and 0 < clip_alpha < 1):
        raise ValueError("need length scales, prior SDs and 0 < clip_alpha < 1")
    grp = np.arange(n) if groups is None else np.asarray(groups)
    if grp.shape != (n,):
        raise ValueError(f"groups must be (N,), got {grp.shape}")
    grp = np.unique(grp, return_inverse=True)[1].astype(np.int64)
    u = latlon_to_xyz(lat, lon, radius_km=1.0)
    w = 1.0 / sig ** 2
    taus = [float(t) for t in prior_sds_km]
    keep = np.ones(n, dtype=bool)
    limit = chi2_isf(clip_alpha, 2)
    best = None
    for it in range(3):  # choose; drop that choice's outliers; choose again (at most twice)
        if not keep.any():
            best = None
            break
        tree = cKDTree(u[keep])
        kernels = {float(ell): _kernel(tree, tree, np.radians(ell)) for ell in length_scales_deg}
        g = np.unique(grp[keep], return_inverse=True)[1]
        best = [_choose_axis(kernels, y[keep, a], w[keep], taus, g) for a in range(2)]
        if it == 2:
            break
        resid = np.full(n, np.inf)
        resid[keep] = w[keep] * sum((y[keep, a] - best[a][0]["pred"]) ** 2 for a in range(2))
        new_keep = keep & (resid <= limit)
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    if best is None:
        zero = (0.0, 0.0)
        return OffsetField(mean_km=zero, length_scale_deg=(float(length_scales_deg[0]),) * 2,
                           prior_sd_km=zero, n_obs=n, n_clipped=int(n - keep.sum()), cv=[],
                           loo_score=(None, None), loo_score_no_field=(None, None),
                           _u=np.zeros((0, 3)), _r=np.zeros((0, 2)), _w=np.zeros(0))
    b = [best[a][0] for a in range(2)]
    mean = np.array([b[a]["mean_km"] for a in range(2)])
    cv = [{"axis": ("east", "north")[a], **row} for a in range(2) for row in best[a][1]]
    return OffsetField(mean_km=tuple(float(m) for m in mean),
                       length_scale_deg=tuple(b[a]["length_scale_deg"] for a in range(2)),
                       prior_sd_km=tuple(b[a]["prior_sd_km"] for a in range(2)), n_obs=n,
                       n_clipped=int(n - keep.sum()), cv=cv,
                       loo_score=tuple(b[a]["loo_score"] for a in range(2)),
                       loo_score_no_field=tuple(_plain_score(best[a][1]) for a in range(2)),
                       _u=u[keep], _r=y[keep] - mean, _w=w[keep])
