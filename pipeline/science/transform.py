"""Transformation of one crater catalogue into the system of another (seed section 3, eq. 2-7).

The seed (Andreev & Nefedyev 2020) brings heterogeneous catalogues into one selenocentric
system with the regression model ``X = A Y + X0 + e`` (eq. 2): ``Y`` the positions of the
source catalogue, ``X`` those of the reference, matched object by object. It compares

* an orthogonal ``A`` (``A^T A = E, det A = 1``, eq. 5) with an offset ``X0`` (and optionally
  a scale): :func:`fit_rigid`, closed-form weighted Umeyama/Kabsch, then Gauss-Newton
  iterations that give the covariance of the rotation vector, offset and scale (eq. 6-7);
* a general affine ``A`` (12 parameters): the degree-1 polynomial;
* polynomials of degree 2 and 3 in the source coordinates whose terms are chosen, per
  coordinate, by full enumeration of the term subsets (the seed's "floating" regression model):
  :func:`pipeline.science.subset_enumeration.enumerate_subsets`, scored by RMS, AIC/BIC and K-fold
  cross-validation (re-exported here).

Everything is weighted least squares with a priori weights ``P`` (eq. 6), covariance
``s0^2 (J^T P J)^-1`` with ``s0^2 = V^T P V / (dof)`` (eq. 7; the seed's ``2n - 3`` is the
2-D special case of "observations minus parameters"), robust reweighting (IRLS, Huber or Tukey
on the 3-D residual length) against mismatches, and diagnostics of the Gauss-Markov conditions
(:func:`pipeline.science.regression_diagnostics.diagnostics`: residual normality, Breusch-Pagan
heteroscedasticity, condition number and variance inflation factors).

Polynomials model the *difference* ``Z = X - Y`` (km) as a function of the source position in
units of the Moon radius, ``u = Y / R`` (R = ``R_MOON_KM``, km): the 20 monomials
``u_x^i u_y^j u_z^k`` with ``i + j + k <= 3``. On the sphere ``u_x^2 + u_y^2 + u_z^2 = 1``, so
some term subsets are exactly collinear (e.g. {1, x^2, y^2, z^2}): the enumeration detects them
from the pivots of the elimination (tolerance = 1 - R^2 of a term on the terms before it) and
leaves them out, which is the seed's "duplicate and correlated polynomial terms".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pipeline.geometry.selenography import R_MOON_KM
from pipeline.science.regression_diagnostics import diagnostics
from pipeline.science.subset_enumeration import (
    SubsetScores,
    choose_subsets,
    cv_subset_rms,
    enumerate_subsets,
    fold_ids,
    naive_subset_rss,
)

__all__ = [
    "poly_exponents",
    "poly_terms",
    "poly_features",
    "crossmatch",
    "prior_weights",
    "robust_weights",
    "tangent_weights",
    "RigidFit",
    "fit_rigid",
    "fit_affine",
    "choose_subsets",
    "LinearFit",
    "fit_linear",
    "SubsetScores",
    "enumerate_subsets",
    "naive_subset_rss",
    "cv_subset_rms",
    "diagnostics",
    "ModelResult",
    "compare_models",
]

# --------------------------------------------------------------------------- polynomial terms


def poly_exponents(degree: int) -> list[tuple[int, int, int]]:
    """Exponents (i, j, k) of the monomials ``x^i y^j z^k`` of total degree <= ``degree``.

    Ordered by total degree, then lexicographically descending: degree 3 gives 20 terms
    (1, x, y, z, x2, xy, xz, y2, yz, z2, x3, ...).
    """
    if degree < 0:
        raise ValueError(f"degree must be >= 0, got {degree}")
    out = []
    for d in range(degree + 1):
        for i in range(d, -1, -1):
            for j in range(d - i, -1, -1):
                out.append((i, j, d - i - j))
    return out


def poly_terms(degree: int) -> list[str]:
    """Readable names of :func:`poly_exponents` (``"1"``, ``"x"``, ``"x2y"`` ...)."""
    names = []
    for e in poly_exponents(degree):
        s = "".join(f"{a}{'' if p == 1 else p}" for a, p in zip("xyz", e, strict=True) if p)
        names.append(s or "1")
    return names


def poly_features(u, *, degree: int) -> np.ndarray:
    """Monomials of the source coordinates.

    Parameters
    ----------
    u : array_like, shape (N, 3)
        Source positions in units of the Moon radius (``Y / R``).
    degree : int
        Highest total degree.

    Returns
    -------
    ndarray, shape (N, T)
        Columns in the order of :func:`poly_exponents`.
    """
    u = np.asarray(u, dtype=float)
    if u.ndim != 2 or u.shape[1] != 3:
        raise ValueError(f"u must have shape (N, 3), got {u.shape}")
    return np.stack([u[:, 0] ** i * u[:, 1] ** j * u[:, 2] ** k
                     for i, j, k in poly_exponents(degree)], axis=1)


# --------------------------------------------------------------------------- matching, weights


def crossmatch(src_xyz, src_d_km, ref_xyz, ref_d_km, *, max_sep=0.5,
               max_diameter_ratio=1.5) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours between two crater lists.

    Parameters
    ----------
    src_xyz, ref_xyz : array_like, shape (N, 3), (M, 3)
        Centres, ME km.
    src_d_km, ref_d_km : array_like, shape (N,), (M,)
        Diameters, km.
    max_sep : float
        Largest centre distance, in units of the pair's mean diameter.
    max_diameter_ratio : float
        Largest ratio larger/smaller of the two diameters.

    Returns
    -------
    i_src, i_ref : ndarray of int, shape (K,)
        Matched index pairs: each is the other's nearest neighbour (among objects of a
        compatible diameter) and the pair passes both thresholds.
    """
    a = np.asarray(src_xyz, float)
    b = np.asarray(ref_xyz, float)
    da = np.asarray(src_d_km, float)
    db = np.asarray(ref_d_km, float)
    if a.ndim != 2 or a.shape[1] != 3 or b.ndim != 2 or b.shape[1] != 3:
        raise ValueError("src_xyz and ref_xyz must have shape (N, 3)")
    if da.shape != (a.shape[0],) or db.shape != (b.shape[0],):
        raise ValueError("diameters must match the positions in length")
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros(0, int), np.zeros(0, int)
    k = min(8, b.shape[0])
    tb = cKDTree(b)
    ta = cKDTree(a)

    def best(tree_pts_d, q, qd, tree, k):
        dist, idx = tree.query(q, k=k)
        dist = dist.reshape(len(q), -1)
        idx = idx.reshape(len(q), -1)
        dd = tree_pts_d[idx]
        ratio = np.maximum(dd, qd[:, None]) / np.minimum(dd, qd[:, None])
        sep = dist / (0.5 * (dd + qd[:, None]))
        ok = (ratio <= max_diameter_ratio) & (sep <= max_sep)
        score = np.where(ok, sep, np.inf)
        j = np.argmin(score, axis=1)
        good = np.isfinite(score[np.arange(len(q)), j])
        return np.where(good, idx[np.arange(len(q)), j], -1)

    a2b = best(db, a, da, tb, k)
    b2a = best(da, b, db, ta, min(8, a.shape[0]))
    i_src = np.flatnonzero(a2b >= 0)
    i_ref = a2b[i_src]
    mutual = b2a[i_ref] == i_src
    return i_src[mutual], i_ref[mutual]


def prior_weights(d_src_km, d_ref_km, *, sigma_frac: float = 0.05,
                  sigma_floor_km: float = 0.1) -> np.ndarray:
    """A priori weights ``P = 1 / sigma^2`` from the diameters (centre error grows with D).

    ``sigma^2 = (f D_src)^2 + (f D_ref)^2 + floor^2``: both catalogues contribute; the
    fraction f = 0.05 is the median centre offset measured between the sources (3.7-5.3 % of
    D, see PROVENANCE). Returned weights are scaled to mean 1.
    """
    a = np.asarray(d_src_km, float)
    b = np.asarray(d_ref_km, float)
    if a.shape != b.shape:
        raise ValueError("diameter arrays must have one shape")
    s2 = (sigma_frac * a) ** 2 + (sigma_frac * b) ** 2 + sigma_floor_km**2
    w = 1.0 / s2
    return w / w.mean()


def robust_weights(resid, weights, *, kind: str = "huber", c: float | None = None,
                   dof: int = 3) -> np.ndarray:
    """IRLS weight factors from 3-D residuals.

    Parameters
    ----------
    resid : array_like, shape (N, 3)
        Residual vectors, km.
    weights : array_like, shape (N,)
        A priori weights P (1 / sigma^2 up to a common factor).
    kind : {"huber", "tukey", "none"}
        The psi function. The standardised length ``t = |v| sqrt(P) / s`` with the robust
        scale ``s = median(|v| sqrt(P)) / median(chi_3)`` is chi_3 distributed for Gaussian
        errors; Huber gives ``min(1, c / t)`` (c = 3.0, about the 97th percentile of chi_3),
        Tukey's biweight ``(1 - (t / c)^2)^2`` for t < c else 0 (c = 4.7).
    c : float, optional
        Tuning constant.
    dof : int
        Dimension of the residual that carries information: 3, or 2 when only its tangential
        part does (positions on the sphere); the scale uses ``median(chi_dof)``.

    Returns
    -------
    ndarray, shape (N,)
        Factors in [0, 1] to multiply ``weights`` by.
    """
    v = np.asarray(resid, float)
    w = np.asarray(weights, float)
    if v.ndim != 2 or v.shape[1] != 3 or w.shape != (v.shape[0],):
        raise ValueError("resid must be (N, 3) and weights (N,)")
    if kind not in ("huber", "tukey", "none"):
        raise ValueError(f"kind must be 'huber', 'tukey' or 'none', got {kind!r}")
    if kind == "none":
        return np.ones(len(w))
    t = np.linalg.norm(v, axis=1) * np.sqrt(w)
    s = np.median(t) / float(stats.chi(dof).median())
    if not s > 0:
        return np.ones(len(w))
    t = t / s
    if kind == "huber":
        c = 3.0 if c is None else c
        return np.minimum(1.0, c / np.maximum(t, 1e-300))
    if kind == "tukey":
        c = 4.7 if c is None else c
        return np.where(t < c, (1 - (t / c) ** 2) ** 2, 0.0)
    raise ValueError(f"kind must be 'huber', 'tukey' or 'none', got {kind!r}")


def _check_pairs(y, x, weights):
    y = np.asarray(y, float)
    x = np.asarray(x, float)
    if y.ndim != 2 or y.shape[1] != 3 or x.shape != y.shape:
        raise ValueError(f"Y and X must both have shape (N, 3), got {y.shape} and {x.shape}")
    w = np.ones(len(y)) if weights is None else np.asarray(weights, float)
    if w.shape != (len(y),) or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("weights must be a finite non-negative (N,) array")
    return y, x, w


# --------------------------------------------------------------------------- rigid model


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of (N, 3) vectors: (N, 3, 3) with [v]x a = v x a."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1),
                     np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], axis=1)


@dataclass
class RigidFit:
    """``X = s R Y + t``: result of :func:`fit_rigid`.

    Attributes
    ----------
    rotation : ndarray, shape (3, 3)
        Orthogonal, det +1.
    offset_km : ndarray, shape (3,)
        ``t`` = X0, ME km.
    scale : float
        ``s`` (1 when not estimated).
    params : ndarray, shape (6,) or (7,)
        Rotation vector (rad, ``R = exp([w]x)``), offset (km) and, if estimated, ``s - 1``.
    cov : ndarray, shape (m, m)
        Covariance of ``params`` (eq. 7).
    s0 : float
        A posteriori standard deviation of unit weight, ``sqrt(V^T P V / (3n - m))``.
    residuals : ndarray, shape (N, 3)
        ``X - (s R Y + t)``, km.
    weights : ndarray, shape (N,)
        Final weights (a priori times robust factors).
    n_iter : int
        IRLS iterations done.
    """

    rotation: np.ndarray
    offset_km: np.ndarray
    scale: float
    params: np.ndarray
    cov: np.ndarray
    s0: float
    residuals: np.ndarray
    weights: np.ndarray
    n_iter: int = 0
    jacobian_cond: float = float("nan")
    names: list = field(default_factory=list)

    @property
    def sigmas(self) -> np.ndarray:
        """Standard errors of :attr:`params`."""
        return np.sqrt(np.clip(np.diag(self.cov), 0, None))

    def apply(self, y) -> np.ndarray:
        """Transform source positions (N, 3) km into the reference system."""
        y = np.asarray(y, float)
        return self.scale * y @ self.rotation.T + self.offset_km


def _umeyama(y: np.ndarray, x: np.ndarray, w: np.ndarray, scale: bool):
    """Weighted closed-form similarity/rigid fit (Umeyama 1991)."""
    ws = w / w.sum()
    my = ws @ y
    mx = ws @ x
    yc = y - my
    xc = x - mx
    cov = (xc * ws[:, None]).T @ yc  # sum w x y^T
    u, sv, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1
    r = u @ np.diag(d) @ vt
    s = 1.0
    if scale:
        var_y = np.sum(ws * np.sum(yc**2, axis=1))
        s = float(np.sum(sv * d) / var_y)
    t = mx - s * r @ my
    return r, t, s


def tangent_weights(x, weights) -> np.ndarray:
    """Per-point 3x3 weight matrices that ignore the radial direction.

    Catalogues give only latitude and longitude: both systems put every object on the sphere,
    so the radial component of a residual carries no information (a shift of the origin is
    seen only through its tangential part ``t - (t . n) n``). The weight matrix
    ``P_i = w_i (I - n_i n_i^T)``, ``n_i = x_i / |x_i|``, makes a fit use only the
    tangential residual (2 observations per object, as in the seed's ``2n - 3``).

    Parameters
    ----------
    x : array_like, shape (N, 3)
        Reference positions (their directions are used).
    weights : array_like, shape (N,)
        Scalar a priori weights.

    Returns
    -------
    ndarray, shape (N, 3, 3)
    """
    x = np.asarray(x, float)
    w = np.asarray(weights, float)
    n = x / np.linalg.norm(x, axis=1, keepdims=True)
    return w[:, None, None] * (np.eye(3)[None] - n[:, :, None] * n[:, None, :])


def _tangential_part(res: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Residuals (N, 3) less their component along the directions of ``x``."""
    n = x / np.linalg.norm(x, axis=1, keepdims=True)
    return res - np.sum(res * n, axis=1, keepdims=True) * n


def _weight_matrices(x, w, tangential: bool) -> np.ndarray:
    if tangential:
        return tangent_weights(x, w)
    return w[:, None, None] * np.eye(3)[None]


def _rigid_jacobian(y, r, s, scale: bool) -> np.ndarray:
    q = y @ r.T
    j = np.zeros((len(y), 3, 7 if scale else 6))
    j[:, :, :3] = s * _skew(q)  # d res / d w  (left perturbation R <- exp([dw]x) R)
    j[:, :, 3:6] = -np.eye(3)
    if scale:
        j[:, :, 6] = -q
    return j


def _rigid_gn(y, x, wm, r, t, s, scale: bool, n_steps: int = 4):
    """Gauss-Newton with per-point weight matrices; returns r, t, s, J^T P J, residuals."""
    for it in range(n_steps + 1):
        res = x - (s * y @ r.T + t)
        j = _rigid_jacobian(y, r, s, scale)
        pj = np.einsum("nab,nbk->nak", wm, j)
        normal = np.einsum("naj,nak->jk", j, pj)
        grad = np.einsum("nak,na->k", pj, res)
        if it == n_steps:
            return r, t, s, normal, res
        step = -np.linalg.solve(normal, grad)
        r = Rotation.from_rotvec(step[:3]).as_matrix() @ r
        t = t + step[3:6]
        if scale:
            s = s + step[6]
    raise AssertionError("unreachable")


def fit_rigid(y, x, *, weights=None, scale: bool = False, robust: str = "huber",
              tangential: bool = False, max_iter: int = 10) -> RigidFit:
    """Fit ``X = s R Y + t`` with R orthogonal (eq. 5), weighted and robust.

    Parameters
    ----------
    y : array_like, shape (N, 3)
        Source positions, km.
    x : array_like, shape (N, 3)
        Reference positions of the same objects, km.
    weights : array_like, shape (N,), optional
        A priori weights P (default 1).
    scale : bool
        Also estimate a scale factor s (not observable with ``tangential``).
    robust : {"huber", "tukey", "none"}
        IRLS reweighting (see :func:`robust_weights`).
    tangential : bool
        Positions are directions on the sphere (no measured heights): weigh only the
        tangential residual (:func:`tangent_weights`); ``dof = 2n - m``.
    max_iter : int
        Largest number of IRLS iterations.

    Returns
    -------
    RigidFit
        Parameters with covariance ``s0^2 (J^T P J)^-1`` (eq. 7); residuals are the full
        3-D vectors (their radial part is ignored when ``tangential``).

    Notes
    -----
    The start is the closed-form weighted Umeyama/Kabsch solution (SVD of the weighted
    cross-covariance, det(R) = +1 enforced); Gauss-Newton iterations on a left rotation
    perturbation then handle the per-point weight matrices and give the normal matrix.
    """
    y, x, w0 = _check_pairs(y, x, weights)
    if scale and tangential:
        raise ValueError("a scale is not observable from positions on the sphere")
    m = 7 if scale else 6
    n_obs = 2 if tangential else 3
    if len(y) * n_obs <= m:
        raise ValueError(f"{len(y)} pairs cannot determine {m} parameters")
    w = w0.copy()
    r, t, s = _umeyama(y, x, w, scale)
    n_iter = 0
    for n_iter in range(1, max_iter + 1):  # noqa: B007
        r, t, s, _, res = _rigid_gn(y, x, _weight_matrices(x, w, tangential), r, t, s, scale,
                                    n_steps=2)
        res_eff = _tangential_part(res, x) if tangential else res
        w_new = w0 * robust_weights(res_eff, w0, kind=robust, dof=n_obs)
        done = robust == "none" or np.max(np.abs(w_new - w)) < 1e-4 * np.max(w0)
        w = w_new
        if done:
            break
    wm = _weight_matrices(x, w, tangential)
    r, t, s, normal, res = _rigid_gn(y, x, wm, r, t, s, scale)
    dof = n_obs * np.count_nonzero(w) - m
    vpv = float(np.einsum("na,nab,nb->", res, wm, res))
    s0 = float(np.sqrt(vpv / max(dof, 1)))
    cov = s0**2 * np.linalg.inv(normal)
    d = np.sqrt(np.diag(normal))
    cond = float(np.linalg.cond(normal / np.outer(d, d)))
    params = np.concatenate([Rotation.from_matrix(r).as_rotvec(), t] + ([[s - 1]] if scale
                                                                        else []))
    names = ["rot_x", "rot_y", "rot_z", "x0_km", "y0_km", "z0_km"] + (["scale-1"] if scale
                                                                         else [])
    return RigidFit(r, t, float(s), params, cov, s0, res, w, n_iter, cond, names)


def fit_affine(y, x, *, weights=None, robust: str = "huber", tangential: bool = False,
               max_iter: int = 10) -> LinearFit:
    """General affine ``X = A Y + X0`` (12 parameters), weighted, robust.

    Parameters
    ----------
    y, x : array_like, shape (N, 3)
        Source and reference positions, km.
    weights : array_like, shape (N,), optional
        A priori weights.
    robust : {"huber", "tukey", "none"}
        IRLS reweighting.
    tangential : bool
        Weigh only the tangential residual (see :func:`tangent_weights`).
    max_iter : int
        Largest number of IRLS iterations.

    Returns
    -------
    LinearFit
        Degree-1 polynomial form (``X - Y = c0 + C u``, ``u = Y / R``); use
        :meth:`LinearFit.affine` for ``A`` and ``X0`` with sigmas. ``cov`` holds the
        per-coordinate blocks of the full 12 x 12 covariance (``full_cov``).
    """
    y, x, w0 = _check_pairs(y, x, weights)
    phi = poly_features(y / R_MOON_KM, degree=1)  # (N, 4)
    z = x - y
    n_obs = 2 if tangential else 3
    j = np.zeros((len(y), 3, 12))
    for c in range(3):
        j[:, c, 4 * c:4 * c + 4] = phi
    # with tangential weights the isotropic scale (C_xx = C_yy = C_zz) moves points radially
    # only: it is not observable, so the fit is constrained to the complement of it
    q = np.eye(12)
    if tangential:
        d = np.zeros(12)
        d[[1, 6, 11]] = 1 / np.sqrt(3)
        q = np.linalg.svd(np.eye(12) - np.outer(d, d))[0][:, :11]

    def solve(w):
        wm = _weight_matrices(x, w, tangential)
        pj = np.einsum("nab,nbk->nak", wm, j) @ q
        normal = np.einsum("naj,nak->jk", j @ q, pj)
        theta = q @ np.linalg.solve(normal, np.einsum("nak,na->k", pj, z))
        return theta, normal, wm

    w = w0.copy()
    for _ in range(max_iter):
        theta, _, _ = solve(w)
        res = z - j @ theta
        res_eff = _tangential_part(res, x) if tangential else res
        w_new = w0 * robust_weights(res_eff, w0, kind=robust, dof=n_obs)
        done = robust == "none" or np.max(np.abs(w_new - w)) < 1e-4 * np.max(w0)
        w = w_new
        if done:
            break
    theta, normal, wm = solve(w)
    res = z - j @ theta
    dof = n_obs * np.count_nonzero(w) - q.shape[1]
    s0 = float(np.sqrt(max(np.einsum("na,nab,nb->", res, wm, res), 0.0) / max(dof, 1)))
    cov = q @ (s0**2 * np.linalg.inv(normal)) @ q.T
    fit = LinearFit(1, [np.arange(4)] * 3, [theta[4 * c:4 * c + 4] for c in range(3)],
                    [cov[4 * c:4 * c + 4, 4 * c:4 * c + 4] for c in range(3)],
                    np.full(3, s0), res, w)
    fit.full_cov = cov
    fit.constraint_basis = q  # (12, 11) when tangential: the estimable directions
    return fit


# --------------------------------------------------------------------------- linear models


@dataclass
class LinearFit:
    """Per-coordinate linear least squares ``Z_c = Phi[:, S_c] beta_c``.

    Attributes
    ----------
    degree : int
        Polynomial degree of the term pool.
    subsets : list of ndarray of int
        Term indices (into :func:`poly_terms`) used for each of the 3 coordinates.
    coef : list of ndarray
        ``beta_c`` (km per unit of the monomial).
    cov : list of ndarray
        Their covariances ``s0_c^2 (Phi_S^T P Phi_S)^-1``.
    s0 : ndarray, shape (3,)
        A posteriori sigma of unit weight per coordinate, km.
    residuals : ndarray, shape (N, 3)
        km.
    weights : ndarray, shape (N,)
        Final weights.
    """

    degree: int
    subsets: list
    coef: list
    cov: list
    s0: np.ndarray
    residuals: np.ndarray
    weights: np.ndarray
    n_iter: int = 0

    @property
    def n_params(self) -> int:
        """Total number of estimated coefficients."""
        return int(sum(len(s) for s in self.subsets))

    def apply(self, y) -> np.ndarray:
        """Transform source positions (N, 3) km: ``Y + Z(Y / R)``."""
        y = np.asarray(y, float)
        phi = poly_features(y / R_MOON_KM, degree=self.degree)
        z = np.stack([phi[:, s] @ b for s, b in zip(self.subsets, self.coef, strict=True)],
                     axis=1)
        return y + z

    def affine(self):
        """``(A, X0, sigma_A, sigma_X0)`` when every coordinate uses exactly {1, x, y, z}."""
        if self.degree < 1 or any(list(s) != [0, 1, 2, 3] for s in self.subsets):
            raise ValueError("not a full affine model")
        a = np.eye(3) + np.stack([b[1:4] for b in self.coef]) / R_MOON_KM
        x0 = np.array([b[0] for b in self.coef])
        sa = np.stack([np.sqrt(np.diag(c))[1:4] for c in self.cov]) / R_MOON_KM
        sx0 = np.array([np.sqrt(c[0, 0]) for c in self.cov])
        return a, x0, sa, sx0


def _solve_subset(phi, z, w, subset):
    a = phi[:, subset]
    sw = np.sqrt(w)
    beta, *_ = np.linalg.lstsq(a * sw[:, None], z * sw, rcond=None)
    res = z - a @ beta
    return beta, res


def fit_linear(y, x, *, degree: int, subsets=None, weights=None, robust: str = "huber",
               max_iter: int = 10) -> LinearFit:
    """Weighted (robust) least squares of ``X - Y`` on monomials of ``Y / R``.

    Parameters
    ----------
    y, x : array_like, shape (N, 3)
        Source and reference positions, km.
    degree : int
        Degree of the term pool (1: affine, 12 parameters with all terms).
    subsets : sequence of 3 index arrays, optional
        Terms per coordinate (default: all terms of the pool for each).
    weights : array_like, shape (N,), optional
        A priori weights.
    robust : {"huber", "tukey", "none"}
        IRLS reweighting on the 3-D residual.
    max_iter : int
        Largest number of IRLS iterations.

    Returns
    -------
    LinearFit
    """
    y, x, w0 = _check_pairs(y, x, weights)
    phi = poly_features(y / R_MOON_KM, degree=degree)
    n_terms = phi.shape[1]
    if subsets is None:
        subsets = [np.arange(n_terms)] * 3
    subsets = [np.asarray(s, dtype=int) for s in subsets]
    if len(subsets) != 3:
        raise ValueError("subsets must hold one index array per coordinate")
    z = x - y
    w = w0.copy()
    n_iter = 0
    for n_iter in range(1, max_iter + 1):  # noqa: B007
        res = np.stack([_solve_subset(phi, z[:, c], w, subsets[c])[1] for c in range(3)], 1)
        w_new = w0 * robust_weights(res, w0, kind=robust)
        done = robust == "none" or np.max(np.abs(w_new - w)) < 1e-4 * np.max(w0)
        w = w_new
        if done:
            break
    coefs, covs, s0s, ress = [], [], [], []
    for c in range(3):
        s = subsets[c]
        beta, res = _solve_subset(phi, z[:, c], w, s)
        dof = np.count_nonzero(w) - len(s)
        s0 = float(np.sqrt(np.sum(w * res**2) / max(dof, 1)))
        a = phi[:, s]
        normal = (a * w[:, None]).T @ a
        covs.append(s0**2 * np.linalg.pinv(normal) if len(s) else np.zeros((0, 0)))
        coefs.append(beta)
        s0s.append(s0)
        ress.append(res)
    return LinearFit(degree, subsets, coefs, covs, np.array(s0s), np.stack(ress, 1), w, n_iter)


# --------------------------------------------------------------------------- comparison


@dataclass
class ModelResult:
    """One model of :func:`compare_models`."""

    name: str
    n_params: int
    rms_km: float          # weighted RMS of the 3-D residual, km
    cv_rms_km: float       # K-fold cross-validated weighted RMS, km
    s0: float              # a posteriori sigma of unit weight (pooled over coordinates)
    params: dict           # name -> (value, sigma)
    diagnostics: dict
    fit: object = field(repr=False, default=None)
    terms: list | None = None   # per coordinate term names (polynomial models)
    selection: dict | None = None  # polynomial models: the subset each criterion picks

    def to_dict(self) -> dict:
        """JSON-ready summary (no arrays)."""
        return {"name": self.name, "n_params": self.n_params, "rms_km": self.rms_km,
                "cv_rms_km": self.cv_rms_km, "s0": self.s0,
                "params": {k: [float(v[0]), float(v[1])] for k, v in self.params.items()},
                "terms": self.terms, "selection": self.selection,
                "diagnostics": self.diagnostics}


def _wrms(res: np.ndarray, w: np.ndarray, x: np.ndarray | None = None) -> float:
    """Weighted RMS of residual vectors; of their tangential part when ``x`` is given."""
    if x is not None:
        res = _tangential_part(res, x)
    return float(np.sqrt(np.sum(w[:, None] * res**2) / w.sum()))


def _rigid_params(fit: RigidFit) -> dict:
    arcsec = 180 / np.pi * 3600
    out = {}
    for i, nm in enumerate(fit.names):
        f = arcsec if nm.startswith("rot") else (1e6 if nm.startswith("scale") else 1.0)
        unit = "_arcsec" if nm.startswith("rot") else ("_ppm" if nm.startswith("scale") else "")
        out[nm + unit] = (fit.params[i] * f, fit.sigmas[i] * f)
    return out


def _linear_params(fit: LinearFit) -> dict:
    names = poly_terms(fit.degree)
    out = {}
    for c, axis in enumerate("xyz"):
        sig = np.sqrt(np.clip(np.diag(fit.cov[c]), 0, None)) if len(fit.subsets[c]) else []
        for j, b, s in zip(fit.subsets[c], fit.coef[c], sig, strict=True):
            out[f"d{axis}[{names[j]}]_km"] = (b, s)
    return out


def _cv_rigid(y, x, w, scale, tangential, k, seed):
    folds = fold_ids(len(y), k, seed)
    sse = 0.0
    for f in range(k):
        tr, te = folds != f, folds == f
        fit = fit_rigid(y[tr], x[tr], weights=w[tr], scale=scale, robust="none",
                        tangential=tangential)
        r = x[te] - fit.apply(y[te])
        r = _tangential_part(r, x[te]) if tangential else r
        sse += np.sum(w[te, None] * r**2)
    return float(np.sqrt(sse / w.sum()))


def _cv_affine(y, x, w, tangential, k, seed):
    folds = fold_ids(len(y), k, seed)
    sse = 0.0
    for f in range(k):
        tr, te = folds != f, folds == f
        fit = fit_affine(y[tr], x[tr], weights=w[tr], robust="none", tangential=tangential)
        r = x[te] - fit.apply(y[te])
        r = _tangential_part(r, x[te]) if tangential else r
        sse += np.sum(w[te, None] * r**2)
    return float(np.sqrt(sse / w.sum()))


def _cv_linear(phi, z, w, subsets, k, seed):
    sse = 0.0
    for c in range(3):
        r = cv_subset_rms(phi, z[:, c], [subsets[c]], weights=w, k=k, seed=seed)[0]
        sse += r**2 * w.sum()
    return float(np.sqrt(sse / w.sum()))


def compare_models(y, x, *, weights=None, robust: str = "huber", degrees=(2, 3),
                   criterion: str = "bic", cv_folds: int = 5, seed: int = 0,
                   hetero_regressors=None, tangential: bool = True) -> list[ModelResult]:
    """Fit and compare the rigid, (similarity,) affine and floating polynomial models.

    Parameters
    ----------
    y, x : array_like, shape (N, 3)
        Matched source and reference positions, km.
    weights : array_like, shape (N,), optional
        A priori weights.
    robust : {"huber", "tukey", "none"}
        IRLS of the rigid model; its final weights are then used by every model so that
        their RMS are comparable (the same points carry the same weights).
    degrees : tuple of int
        Polynomial degrees whose term subsets are enumerated (2: 10 terms, 3: 20 terms).
    criterion : {"bic", "aic", "cv", "rms"}
        How the floating model's subset is chosen per coordinate (see
        :func:`choose_subsets`).
    cv_folds : int
        Folds of the cross-validation.
    seed : int
        Seed of the folds and subsamples.
    hetero_regressors : array_like, shape (N, q), optional
        Regressors of the Breusch-Pagan test (default: source position u).
    tangential : bool
        Positions are directions on the sphere (catalogues without measured heights): the
        rigid and affine models weigh only tangential residuals and no scale is fitted;
        otherwise a similarity model (rigid + scale) is added.

    Returns
    -------
    list of ModelResult
        ``rigid``, ``similarity`` (3-D only), ``affine``, ``poly{d}`` (floating), in order.
        RMS values are the weighted RMS of the 3-D residual (tangential for positions on
        the sphere: the radial parts are below a metre), km; ``cv_rms_km`` the same from
        K-fold cross-validation.
    """
    y, x, w0 = _check_pairs(y, x, weights)
    u = y / R_MOON_KM
    hr = u if hetero_regressors is None else hetero_regressors
    tan = x if tangential else None
    rigid = fit_rigid(y, x, weights=w0, robust=robust, tangential=tangential)
    w = rigid.weights
    results = []
    rigid_models = [("rigid", False)] + ([] if tangential else [("similarity", True)])
    for name, sc in rigid_models:
        f = rigid if not sc else fit_rigid(y, x, weights=w, scale=True, robust="none")
        jac = _rigid_jacobian(y, f.rotation, f.scale, sc)
        results.append(ModelResult(
            name, len(f.params), _wrms(f.residuals, w, tan),
            _cv_rigid(y, x, w, sc, tangential, cv_folds, seed), f.s0, _rigid_params(f),
            diagnostics(f.residuals, w, jac, hetero_regressors=hr, tangent_at=tan, seed=seed),
            f))
    z = x - y
    aff = fit_affine(y, x, weights=w, robust="none", tangential=tangential)
    a, x0, sa, sx0 = aff.affine()
    params = {f"A{i + 1}{j + 1}": (a[i, j], sa[i, j]) for i in range(3) for j in range(3)}
    params.update({f"{ax}0_km": (x0[i], sx0[i]) for i, ax in enumerate("xyz")})
    jac = np.zeros((len(y), 3, 12))
    for c in range(3):
        jac[:, c, 4 * c:4 * c + 4] = poly_features(u, degree=1)
    jac = jac @ aff.constraint_basis  # the estimable parameters only
    results.append(ModelResult(
        "affine", 11 if tangential else 12, _wrms(aff.residuals, w, tan),
        _cv_affine(y, x, w, tangential, cv_folds, seed),
        float(aff.s0[0]), params,
        diagnostics(aff.residuals, w, jac, hetero_regressors=hr, tangent_at=tan, seed=seed),
        aff))
    for deg in degrees:
        phi = poly_features(u, degree=deg)
        scores = enumerate_subsets(phi, z, weights=w)
        names = poly_terms(deg)
        selection = {}
        for crit in ("rms", "aic", "bic", "cv"):
            ch = choose_subsets(scores, phi, z, w, criterion=crit, k=cv_folds, seed=seed)
            f_c = fit_linear(y, x, degree=deg, subsets=ch, weights=w, robust="none")
            selection[crit] = {"n_terms": [len(c) for c in ch],
                               "terms": [[names[j] for j in c] for c in ch],
                               "rms_km": _wrms(f_c.residuals, w, tan),
                               "cv_rms_km": _cv_linear(phi, z, w, ch, cv_folds, seed)}
        chosen = choose_subsets(scores, phi, z, w, criterion=criterion, k=cv_folds, seed=seed)
        fit = fit_linear(y, x, degree=deg, subsets=chosen, weights=w, robust="none")
        diag = diagnostics(fit.residuals, w, phi[:, chosen[0]], hetero_regressors=hr,
                           tangent_at=tan, seed=seed)
        # multicollinearity per coordinate (each has its own design)
        per = [diagnostics(fit.residuals, w, phi[:, c], hetero_regressors=hr, seed=seed)
               for c in chosen]
        diag["condition_number"] = max(d["condition_number"] for d in per)
        diag["vif"] = {ax: dict(zip([names[j] for j in c], d["vif"], strict=True))
                       for ax, c, d in zip("xyz", chosen, per, strict=True)}
        if tangential:
            vt = _tangential_part(fit.residuals, x)
            s0 = float(np.sqrt(np.sum(w[:, None] * vt**2) /
                               max(2 * np.count_nonzero(w) - fit.n_params, 1)))
        else:
            s0 = float(np.sqrt(np.mean(fit.s0**2)))
        results.append(ModelResult(
            f"poly{deg}", fit.n_params, _wrms(fit.residuals, w, tan),
            _cv_linear(phi, z, w, chosen, cv_folds, seed), s0, _linear_params(fit), diag,
            fit, [[names[j] for j in c] for c in chosen], selection))
    return results
