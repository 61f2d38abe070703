"""Regional position offsets of a crater catalogue, by kernel regression on the sphere.

A source catalogue's centres can be off by a few hundred metres over a region (the LROC
5-20 km catalogue lies 0.3 km west of the IAU gazetteer and of Salamuniccar over
120-180 E and nowhere else: ``docs/catalogue.md``). Given the craters that this catalogue
shares with reference catalogues, and the offset of each reference position from this
catalogue's (km east and north along the surface), :func:`fit_offset_field` estimates the
smooth field of that offset:

* each shared crater is an observation ``y_i`` (2,) km with standard deviation
  ``sigma_i`` (its two catalogues' position noise);
* at a point x the field is the Nadaraya-Watson mean with a Gaussian kernel in the central
  angle, shrunk towards zero by a prior standard deviation ``tau`` of the field::

      f(x) = sum_i K_i w_i y_i / (sum_i K_i w_i + 1 / tau**2),
      K_i = exp(-theta_i**2 / (2 l**2)),  w_i = 1 / sigma_i**2,

  with the approximate standard error ``(sum_i K_i w_i + 1 / tau**2) ** -0.5`` per axis;
* the length scale ``l`` and ``tau`` are chosen by leave-one-out cross-validation (the
  weighted squared error of each observation predicted without itself), among them
  ``tau = 0``: no field, chosen when no smoothing predicts better than zero;
* observations whose leave-one-out residual fails the chi-square test at ``clip_alpha``
  (two degrees of freedom) are dropped and the choice is made again (mismatched craters).

:func:`east_north_km` gives the offsets in the local east/north frame and
:func:`shift_latlon` applies a field to positions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from pipeline.selenography import R_MOON_KM, latlon_to_xyz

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


def _sums(tree_q, u_obs, wy, w, length_rad):
    """Kernel sums at the query tree's points: (S (M, 2), W (M,)) of K w y and K w."""
    tree_o = cKDTree(u_obs)
    chord = 2.0 * np.sin(min(_CUTOFF * length_rad, np.pi) / 2.0)
    sdm = tree_q.sparse_distance_matrix(tree_o, chord, output_type="coo_matrix")
    theta = 2.0 * np.arcsin(np.clip(sdm.data / 2.0, 0.0, 1.0))
    k = np.exp(-0.5 * (theta / length_rad) ** 2)
    m = tree_q.n
    s = np.zeros((m, 2))
    wsum = np.zeros(m)
    np.add.at(wsum, sdm.row, k * w[sdm.col])
    for a in range(2):
        np.add.at(s[:, a], sdm.row, k * wy[sdm.col, a])
    return s, wsum


@dataclass(frozen=True)
class OffsetField:
    """A fitted regional offset field (see the module docstring); call it at positions.

    Attributes
    ----------
    length_scale_deg, prior_sd_km : float
        The chosen kernel length scale and prior standard deviation (0: no field).
    n_obs, n_clipped : int
        Observations given, and dropped as outliers.
    cv : list of dict
        Per (length scale, prior SD): the leave-one-out score (mean chi-square per
        observation, 2 expected without a field to find).
    """

    length_scale_deg: float
    prior_sd_km: float
    n_obs: int
    n_clipped: int
    cv: list = field(repr=False)
    _u: np.ndarray = field(repr=False)
    _wy: np.ndarray = field(repr=False)
    _w: np.ndarray = field(repr=False)

    def __call__(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """The field at positions.

        Parameters
        ----------
        lat_deg, lon_deg : array_like, shape (M,)
            Positions, deg.

        Returns
        -------
        offset_km : ndarray, shape (M, 2)
            East and north offset, km (zeros when no field was chosen).
        se_km : ndarray, shape (M,)
            Approximate standard error per axis, km (the prior SD far from any observation;
            0 when no field was chosen).
        """
        lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
        if lat.ndim != 1 or lon.shape != lat.shape:
            raise ValueError("lat_deg and lon_deg must be 1-D of one length")
        if self.prior_sd_km == 0.0 or lat.size == 0:
            return np.zeros((lat.size, 2)), np.zeros(lat.size)
        tree_q = cKDTree(latlon_to_xyz(lat, lon, radius_km=1.0))
        s, wsum = _sums(tree_q, self._u, self._wy, self._w, np.radians(self.length_scale_deg))
        den = wsum + 1.0 / self.prior_sd_km ** 2
        return s / den[:, None], 1.0 / np.sqrt(den)


def _loo(u, y, w, length_rad, taus):
    """Leave-one-out chi-square per observation, (len(taus), N)."""
    tree = cKDTree(u)
    s, wsum = _sums(tree, u, w[:, None] * y, w, length_rad)
    s_o, w_o = s - w[:, None] * y, wsum - w  # the observation itself has K = 1
    out = []
    for tau in taus:
        if tau == 0.0:
            pred = np.zeros_like(y)
        else:
            pred = s_o / (w_o + 1.0 / tau ** 2)[:, None]
        out.append(w * np.sum((y - pred) ** 2, axis=1))
    return np.array(out)


def fit_offset_field(lat_deg, lon_deg, offset_km, sigma_km, *,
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
    length_scales_deg, prior_sds_km : sequence of float, optional
        The candidates of the cross-validation (see the module docstring); ``prior_sds_km``
        should hold 0 (no field).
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
    u = latlon_to_xyz(lat, lon, radius_km=1.0)
    w = 1.0 / sig ** 2
    taus = [float(t) for t in prior_sds_km]
    keep = np.ones(n, dtype=bool)
    limit = chi2.isf(clip_alpha, 2)
    for it in range(3):  # choose; drop that choice's outliers; choose again (at most twice)
        best, cv = None, []
        if keep.any():
            for ell in length_scales_deg:
                scores = _loo(u[keep], y[keep], w[keep], np.radians(ell), taus).mean(axis=1)
                for tau, sc in zip(taus, scores, strict=True):
                    cv.append({"length_scale_deg": float(ell), "prior_sd_km": tau,
                               "loo_chi2": float(sc)})
                    if best is None or sc < best[0] - 1e-12:
                        best = (sc, float(ell), tau)
        if best is None or it == 2:
            break
        _, ell, tau = best
        r = np.full(n, np.inf)
        r[keep] = _loo(u[keep], y[keep], w[keep], np.radians(ell), [tau])[0]
        new_keep = keep & (r <= limit)
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    ell, tau = (float(length_scales_deg[0]), 0.0) if best is None else best[1:]
    return OffsetField(length_scale_deg=ell, prior_sd_km=tau, n_obs=n,
                       n_clipped=int(n - keep.sum()), cv=cv, _u=u[keep],
                       _wy=(w[:, None] * y)[keep], _w=w[keep])
