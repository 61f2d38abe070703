"""Spherical-harmonic models of the lunar radius and the centre-of-figure offset (seed eq. 8-9).

The radius (or height) function on the sphere is expanded in real, fully (4-pi) normalised
spherical harmonics without the Condon-Shortley phase, the convention of geodesy and of
SHTOOLS' ``4pi`` normalisation::

    h(lat, lon) = sum_{n=0..N} sum_{m=0..n} (C_nm cos(m lon) + S_nm sin(m lon)) Pbar_nm(sin lat)

with ``(1 / 4 pi) * integral(Ybar_nm^2 dOmega) = 1``. Then ``Pbar_10(sin lat) = sqrt(3) sin lat``
and ``Pbar_11(sin lat) = sqrt(3) cos lat``, so the degree-1 part of the expansion is
``sqrt(3) (C11, S11, C10) . u`` with ``u`` the unit vector (x, y, z) of the ME frame. A sphere of
radius ``a`` whose centre is displaced by ``d`` from the origin has, to first order in
``|d| / a``, the radius ``r(u) = a + d . u``; hence the centre-of-figure offset from the origin
(the centre of mass for a Moon-fixed, CoM-centred DEM) is (seed eq. 9, in ME axes)::

    d = sqrt(3) * (C11, S11, C10)     [same unit as h]

Two estimators are given: :func:`fit_sh_grid` integrates a complete regular latitude/longitude
grid with exact cell-area weights (a discrete quadrature, FFT-like separable sums, exact for the
grid's piecewise-constant interpretation up to O(cell^2) for low degrees) and
:func:`fit_sh_points` solves a weighted least-squares problem for scattered samples (catalogue
objects, grids with holes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.special import sph_legendre_p_all

__all__ = [
    "ShCoefficients",
    "legendre_bar",
    "sh_design",
    "fit_sh_grid",
    "fit_sh_points",
    "cof_offset",
    "cell_area_weights",
    "fit_sh_raster",
]


@dataclass(frozen=True)
class ShCoefficients:
    """Real 4-pi normalised spherical-harmonic coefficients.

    Attributes
    ----------
    c, s : ndarray, shape (N+1, N+1)
        ``c[n, m]`` = C_nm and ``s[n, m]`` = S_nm (zero for m > n and for S_n0), in the unit of
        the fitted function (km here).
    sigma_c, sigma_s : ndarray, shape (N+1, N+1) or None
        Formal standard errors (least-squares fits only).
    rms : float
        RMS of the fit residuals (same unit), area weighted.
    n_samples : int
        Number of samples (grid cells or points) used.
    """

    c: np.ndarray
    s: np.ndarray
    sigma_c: np.ndarray | None
    sigma_s: np.ndarray | None
    rms: float
    n_samples: int

    @property
    def degree(self) -> int:
        """Maximum degree N of the expansion."""
        return self.c.shape[0] - 1


def legendre_bar(sin_lat, *, degree: int) -> np.ndarray:
    """Fully (4-pi) normalised associated Legendre functions, no Condon-Shortley phase.

    Parameters
    ----------
    sin_lat : array_like, shape (K,)
        Sine of the (planetocentric) latitude.
    degree : int
        Maximum degree N >= 0.

    Returns
    -------
    ndarray, shape (N+1, N+1, K)
        ``P[n, m]`` = Pbar_nm(sin_lat) for m <= n, zero above the diagonal.

    Notes
    -----
    Built on :func:`scipy.special.sph_legendre_p_all`, which returns the orthonormal
    (``integral |Y|^2 dOmega = 1``) functions with the Condon-Shortley phase; they are rescaled
    by ``(-1)^m sqrt(4 pi (2 - delta_m0))``.
    """
    x = np.atleast_1d(np.asarray(sin_lat, dtype=float))
    if x.ndim != 1:
        raise ValueError(f"sin_lat must have shape (K,), got {x.shape}")
    if degree < 0:
        raise ValueError(f"degree must be >= 0, got {degree}")
    theta = np.arccos(np.clip(x, -1.0, 1.0))  # colatitude
    raw = np.asarray(sph_legendre_p_all(degree, degree, theta))
    if raw.ndim == 4:  # (diff, n, m, K) in some scipy versions
        raw = raw[0]
    raw = np.real(raw[:, : degree + 1, :])  # orders 0..N (non-negative orders come first)
    m = np.arange(degree + 1)
    scale = ((-1.0) ** m) * np.sqrt(4.0 * np.pi * np.where(m == 0, 1.0, 2.0))
    out = raw * scale[None, :, None]
    n_idx, m_idx = np.meshgrid(np.arange(degree + 1), m, indexing="ij")
    out[m_idx > n_idx] = 0.0
    return out


def _nm_list(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Column order of the design matrix: (n, m, is_sine) for C_nm (all) then S_nm (m >= 1)."""
    n_c, m_c = np.array([(n, m) for n in range(degree + 1) for m in range(n + 1)]).T
    n_s, m_s = np.array([(n, m) for n in range(1, degree + 1) for m in range(1, n + 1)]
                        or np.zeros((0, 2), int)).reshape(-1, 2).T
    n_all = np.concatenate([n_c, n_s])
    m_all = np.concatenate([m_c, m_s])
    sine = np.concatenate([np.zeros(n_c.size, bool), np.ones(n_s.size, bool)])
    return n_all.astype(int), m_all.astype(int), sine


def sh_design(lat_deg, lon_deg, *, degree: int) -> np.ndarray:
    """Design matrix of the real 4-pi normalised harmonics at scattered points.

    Parameters
    ----------
    lat_deg, lon_deg : array_like, shape (K,)
        Planetocentric latitude and east longitude, degrees.
    degree : int
        Maximum degree N.

    Returns
    -------
    ndarray, shape (K, (N+1)^2)
        Columns: C_nm for n = 0..N, m = 0..n (in that order), then S_nm for n = 1..N,
        m = 1..n.
    """
    lat = np.atleast_1d(np.asarray(lat_deg, dtype=float))
    lon = np.atleast_1d(np.asarray(lon_deg, dtype=float))
    if lat.shape != lon.shape or lat.ndim != 1:
        raise ValueError(f"lat_deg and lon_deg must be equal (K,) arrays, got {lat.shape}, "
                         f"{lon.shape}")
    p = legendre_bar(np.sin(np.radians(lat)), degree=degree)  # (N+1, N+1, K)
    n_all, m_all, sine = _nm_list(degree)
    lam = np.radians(lon)
    trig = np.where(sine[:, None], np.sin(m_all[:, None] * lam[None, :]),
                    np.cos(m_all[:, None] * lam[None, :]))
    return (p[n_all, m_all, :] * trig).T


def _to_matrices(vec: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    n_all, m_all, sine = _nm_list(degree)
    c = np.zeros((degree + 1, degree + 1))
    s = np.zeros((degree + 1, degree + 1))
    c[n_all[~sine], m_all[~sine]] = vec[~sine]
    s[n_all[sine], m_all[sine]] = vec[sine]
    return c, s


def cell_area_weights(lat_deg, *, dlat_deg: float | None = None) -> np.ndarray:
    """Relative area of grid cells centred at ``lat_deg`` (per unit longitude width).

    Parameters
    ----------
    lat_deg : array_like, shape (H,)
        Cell-centre latitudes, degrees, equally spaced.
    dlat_deg : float, optional
        Cell height, degrees (default: the spacing of ``lat_deg``).

    Returns
    -------
    ndarray, shape (H,)
        ``sin(lat + dlat/2) - sin(lat - dlat/2)`` (exact spherical zone areas / (R^2 dlon)).
    """
    lat = np.asarray(lat_deg, dtype=float)
    if lat.ndim != 1:
        raise ValueError(f"lat_deg must have shape (H,), got {lat.shape}")
    if dlat_deg is None:
        if lat.size < 2:
            raise ValueError("dlat_deg is needed for a single latitude row")
        dlat_deg = float(np.abs(np.median(np.diff(lat))))
    top = np.radians(np.clip(lat + dlat_deg / 2, -90, 90))
    bot = np.radians(np.clip(lat - dlat_deg / 2, -90, 90))
    return np.sin(top) - np.sin(bot)


def fit_sh_grid(lat_deg, lon_deg, values, *, degree: int) -> ShCoefficients:
    """Coefficients of a complete global regular grid by area-weighted quadrature.

    Parameters
    ----------
    lat_deg : array_like, shape (H,)
        Cell-centre latitudes, degrees, equally spaced, covering -90..90.
    lon_deg : array_like, shape (W,)
        Cell-centre east longitudes, degrees, equally spaced, covering 360 deg.
    values : array_like, shape (H, W)
        Function values (e.g. height in km); no NaN (use :func:`fit_sh_points` for holes).
    degree : int
        Maximum degree N (N < W / 2).

    Returns
    -------
    ShCoefficients
        ``C_nm = (1 / 4 pi) sum_cells f Ybar_nm dA`` and likewise S_nm; ``rms`` is the
        area-weighted RMS of the residual of the degree-N synthesis.

    Notes
    -----
    Each cell is taken as constant over its area: the longitude integrals of cos/sin(m lon)
    over the cell are exact (a sinc factor) and the latitude integrals of Pbar_nm over each
    zone are done by 8-point Gauss-Legendre quadrature in ``sin(lat)``, so a constant gives
    exactly zero above degree 0 (a midpoint rule would leak ~1e-5 of the 1737 km mean radius
    into the zonal terms). The sums are separable (one matrix product per order): O(H W N);
    for LDEM_4 (720 x 1440) and N = 10 it takes a fraction of a second.
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    f = np.asarray(values, dtype=float)
    if f.shape != (lat.size, lon.size) or lat.ndim != 1 or lon.ndim != 1:
        raise ValueError(f"values must have shape (H, W) = ({lat.size}, {lon.size}), got "
                         f"{f.shape}")
    if not np.all(np.isfinite(f)):
        raise ValueError("values contain NaN/inf: use fit_sh_points for incomplete grids")
    if 2 * degree >= lon.size:
        raise ValueError(f"degree {degree} too high for {lon.size} longitudes")
    dlon = np.radians(abs(float(np.median(np.diff(lon)))))
    if abs(dlon * lon.size - 2 * np.pi) > 1e-6 * 2 * np.pi:
        raise ValueError("the grid does not cover 360 deg of longitude")
    dlat = abs(float(np.median(np.diff(lat))))
    w_lat = cell_area_weights(lat, dlat_deg=dlat)  # (H,)
    if abs(w_lat.sum() - 2.0) > 1e-6:
        raise ValueError("the grid does not cover -90..90 deg of latitude")
    lam = np.radians(lon)
    m = np.arange(degree + 1)
    cos_m = np.cos(m[:, None] * lam[None, :])  # (M, W)
    sin_m = np.sin(m[:, None] * lam[None, :])
    # exact integral of cos/sin(m lon) over a cell of width dlon, centred at lon_j
    sinc = np.ones(degree + 1)
    sinc[1:] = np.sin(m[1:] * dlon / 2) / (m[1:] * dlon / 2)
    a_m = f @ cos_m.T * dlon * sinc  # (H, M)
    b_m = f @ sin_m.T * dlon * sinc
    # exact integral of Pbar_nm(x) dx over each band x = sin(lat) (Gauss-Legendre, 8 nodes)
    x_top = np.sin(np.radians(np.clip(lat + dlat / 2, -90, 90)))
    x_bot = np.sin(np.radians(np.clip(lat - dlat / 2, -90, 90)))
    gx, gw = np.polynomial.legendre.leggauss(8)
    half = (x_top - x_bot) / 2
    nodes = ((x_top + x_bot) / 2)[:, None] + half[:, None] * gx[None, :]  # (H, 8)
    pn = legendre_bar(nodes.ravel(), degree=degree).reshape(degree + 1, degree + 1, lat.size, 8)
    band = np.einsum("nmhk,k,h->nmh", pn, gw, half)  # (N+1, M, H)
    c = np.einsum("nmh,hm->nm", band, a_m) / (4 * np.pi)
    s = np.einsum("nmh,hm->nm", band, b_m) / (4 * np.pi)
    p = legendre_bar(np.sin(np.radians(lat)), degree=degree)  # (N+1, M, H), for the synthesis
    s[:, 0] = 0.0
    # residual of the synthesis, area weighted
    synth = np.einsum("nmh,nm,mw->hw", p, c, cos_m) + np.einsum("nmh,nm,mw->hw", p, s, sin_m)
    res = f - synth
    rms = float(np.sqrt(np.sum(w_lat[:, None] * res**2) / (w_lat.sum() * lon.size)))
    return ShCoefficients(c=c, s=s, sigma_c=None, sigma_s=None, rms=rms, n_samples=f.size)


def fit_sh_points(lat_deg, lon_deg, values, *, degree: int, weights=None,
                  chunk: int = 20000) -> ShCoefficients:
    """Weighted least-squares spherical-harmonic fit to scattered samples.

    Parameters
    ----------
    lat_deg, lon_deg, values : array_like, shape (K,)
        Planetocentric latitude, east longitude (degrees) and the function value (km).
    degree : int
        Maximum degree N; needs K well above (N+1)^2 and a coverage that constrains it.
    weights : array_like, shape (K,), optional
        Relative weights, e.g. the area each sample represents (default: equal).
    chunk : int
        Samples per block when the normal equations are accumulated.

    Returns
    -------
    ShCoefficients
        Coefficients with formal sigmas ``sqrt(diag(s0^2 (A^T W A)^-1))`` where
        ``s0^2 = r^T W r / (K - (N+1)^2)`` with weights scaled to mean 1.
    """
    lat = np.atleast_1d(np.asarray(lat_deg, dtype=float))
    lon = np.atleast_1d(np.asarray(lon_deg, dtype=float))
    v = np.atleast_1d(np.asarray(values, dtype=float))
    if not (lat.shape == lon.shape == v.shape) or lat.ndim != 1:
        raise ValueError("lat_deg, lon_deg and values must be (K,) arrays of one length")
    w = np.ones_like(v) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != v.shape or np.any(w < 0):
        raise ValueError("weights must be a non-negative (K,) array")
    ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(v) & (w > 0)
    lat, lon, v, w = lat[ok], lon[ok], v[ok], w[ok]
    ncoef = (degree + 1) ** 2
    if v.size <= ncoef:
        raise ValueError(f"{v.size} samples cannot determine {ncoef} coefficients")
    w = w / w.mean()
    # normal equations accumulated in chunks: memory O(chunk * (N+1)^2), any number of samples
    normal = np.zeros((ncoef, ncoef))
    rhs = np.zeros(ncoef)
    vwv = 0.0
    for start in range(0, v.size, chunk):
        sl = slice(start, start + chunk)
        a = sh_design(lat[sl], lon[sl], degree=degree)
        aw = a * w[sl, None]
        normal += aw.T @ a
        rhs += aw.T @ v[sl]
        vwv += float(np.sum(w[sl] * v[sl] ** 2))
    try:
        coef = scipy.linalg.solve(normal, rhs, assume_a="pos")
    except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
        raise ValueError("the samples do not determine the coefficients (coverage too "
                         "poor for this degree)") from None
    rwr = max(vwv - 2 * coef @ rhs + coef @ normal @ coef, 0.0)
    dof = v.size - ncoef
    s0sq = rwr / dof
    cov = s0sq * np.linalg.inv(normal)
    sig = np.sqrt(np.clip(np.diag(cov), 0, None))
    rms = float(np.sqrt(rwr / w.sum()))
    c, s = _to_matrices(coef, degree)
    sc, ss = _to_matrices(sig, degree)
    return ShCoefficients(c=c, s=s, sigma_c=sc, sigma_s=ss, rms=rms, n_samples=int(v.size))


def cof_offset(coef: ShCoefficients) -> tuple[np.ndarray, np.ndarray | None]:
    """Centre-of-figure offset from the degree-1 coefficients (seed eq. 9, ME axes).

    Parameters
    ----------
    coef : ShCoefficients
        Expansion of the radius (or height) function, degree >= 1, in km.

    Returns
    -------
    offset : ndarray, shape (3,)
        ``sqrt(3) * (C11, S11, C10)``: the CoF minus the frame origin along ME x (towards
        Earth), y (east), z (north), km.
    sigma : ndarray, shape (3,) or None
        Formal standard errors when the fit has them.
    """
    if coef.degree < 1:
        raise ValueError("the expansion needs degree >= 1 for a centre-of-figure offset")
    off = np.sqrt(3.0) * np.array([coef.c[1, 1], coef.s[1, 1], coef.c[1, 0]])
    sig = None
    if coef.sigma_c is not None and coef.sigma_s is not None:
        sig = np.sqrt(3.0) * np.array([coef.sigma_c[1, 1], coef.sigma_s[1, 1],
                                       coef.sigma_c[1, 0]])
    return off, sig


def fit_sh_raster(lat_deg, lon_deg, values, *, degree: int) -> tuple[ShCoefficients, str]:
    """Spherical-harmonic fit of a latitude/longitude raster, by the best method it allows.

    Parameters
    ----------
    lat_deg : array_like, shape (H,)
        Cell-centre latitudes, degrees, equally spaced.
    lon_deg : array_like, shape (W,)
        Cell-centre east longitudes, degrees, equally spaced.
    values : array_like, shape (H, W)
        Heights (km); NaN where nodata.
    degree : int
        Maximum degree N.

    Returns
    -------
    coef : ShCoefficients
    method : str
        ``"quadrature"`` (:func:`fit_sh_grid`) for a complete grid covering the sphere
        exactly, else ``"least-squares"`` (:func:`fit_sh_points` on the valid cells weighted by
        their areas), e.g. for a grid with holes or one whose cells do not tile 360 x 180 deg.
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    f = np.asarray(values, dtype=float)
    if lat.ndim != 1 or lon.ndim != 1 or f.shape != (lat.size, lon.size):
        raise ValueError("a raster needs lat (H,), lon (W,) and values (H, W)")
    try:
        return fit_sh_grid(lat, lon, f, degree=degree), "quadrature"
    except ValueError:
        pass
    # weighted least squares; the design of a row is Pbar(lat_i) times the longitude terms,
    # so the Legendre functions are evaluated once per row, not once per cell
    dlat = abs(float(np.median(np.diff(lat))))
    area = cell_area_weights(lat, dlat_deg=dlat)
    ok = np.isfinite(f)
    n_all, m_all, sine = _nm_list(degree)
    ncoef = n_all.size
    if ok.sum() <= ncoef:
        raise ValueError(f"{int(ok.sum())} valid cells cannot determine {ncoef} coefficients")
    lam = np.radians(lon)
    trig = np.where(sine[None, :], np.sin(lam[:, None] * m_all[None, :]),
                    np.cos(lam[:, None] * m_all[None, :]))  # (W, ncoef)
    p = legendre_bar(np.sin(np.radians(lat)), degree=degree)[n_all, m_all, :].T  # (H, ncoef)
    wmean = float(np.sum(area[:, None] * ok) / ok.sum())
    normal = np.zeros((ncoef, ncoef))
    rhs = np.zeros(ncoef)
    vwv = 0.0
    for i in range(lat.size):
        good = ok[i]
        if not good.any():
            continue
        a = p[i][None, :] * trig[good]
        wi = area[i] / wmean
        normal += wi * (a.T @ a)
        rhs += wi * (a.T @ f[i, good])
        vwv += wi * float(np.sum(f[i, good] ** 2))
    try:
        coef = scipy.linalg.solve(normal, rhs, assume_a="pos")
    except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
        raise ValueError("the raster does not determine the coefficients at this degree") \
            from None
    rwr = max(vwv - 2 * coef @ rhs + coef @ normal @ coef, 0.0)
    n_ok = int(ok.sum())
    cov = rwr / (n_ok - ncoef) * np.linalg.inv(normal)
    sig = np.sqrt(np.clip(np.diag(cov), 0, None))
    c, s_ = _to_matrices(coef, degree)
    sc, ss = _to_matrices(sig, degree)
    rms = float(np.sqrt(rwr / n_ok))
    return ShCoefficients(c=c, s=s_, sigma_c=sc, sigma_s=ss, rms=rms, n_samples=n_ok), \
        "least-squares"
