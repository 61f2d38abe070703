"""Diagnostics of the Gauss-Markov conditions of a least-squares fit.

The seed (section 3) asks that the "basic conditions of the least-squares method (e.g. the
Gauss-Markov conditions)" be checked and the estimation adapted when they fail.
:func:`diagnostics` tests normality of the standardised residuals (scipy.stats), constant
variance (Koenker's Breusch-Pagan) and multicollinearity (condition number, VIFs, parameter
correlations) of one fit.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["diagnostics", "tangent_basis"]




def _vif(design: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Variance inflation factors of the non-constant columns (weighted)."""
    ws = w / w.sum()
    mu = ws @ design
    xc = (design - mu) * np.sqrt(ws)[:, None]
    sd = np.sqrt(np.sum(xc**2, axis=0))
    keep = sd > 1e-12 * max(1.0, float(np.max(np.abs(design))))
    corr = (xc[:, keep] / sd[keep]).T @ (xc[:, keep] / sd[keep])
    out = np.full(design.shape[1], np.nan)
    try:
        out[keep] = np.diag(np.linalg.inv(corr))
    except np.linalg.LinAlgError:
        out[keep] = np.inf
    return out


def tangent_basis(x: np.ndarray) -> np.ndarray:
    """(N, 2, 3) east and north unit vectors at the directions of ``x``."""
    n = x / np.linalg.norm(x, axis=1, keepdims=True)
    east = np.cross(np.array([0.0, 0.0, 1.0]), n)
    ne = np.linalg.norm(east, axis=1, keepdims=True)
    east = np.where(ne > 1e-12, east / np.where(ne > 0, ne, 1), np.array([0.0, 1.0, 0.0]))
    north = np.cross(n, east)
    return np.stack([east, north], axis=1)


def diagnostics(resid, weights, design, *, hetero_regressors=None, tangent_at=None,
                seed: int = 0) -> dict:
    """Checks of the Gauss-Markov conditions of a fit.

    Parameters
    ----------
    resid : array_like, shape (N, 3)
        Residuals, km.
    weights : array_like, shape (N,)
        Scalar weights used in the fit (zero-weight points are left out).
    design : array_like, shape (N, m) or (N, 3, m)
        The design (Jacobian) of the fit, for the condition number and VIFs.
    hetero_regressors : array_like, shape (N, q), optional
        Variables the error variance may depend on (default: the design's columns).
    tangent_at : array_like, shape (N, 3), optional
        Reference positions: when given, residuals are expressed in their local (east, north)
        components and the radial part is dropped (positions on the sphere).
    seed : int
        Seed of the subsample for the Shapiro-Wilk test (at most 5000 values).

    Returns
    -------
    dict
        ``normality``: D'Agostino-Pearson K^2, Jarque-Bera and Shapiro-Wilk p-values, skewness
        and excess kurtosis of the standardised residual components; ``breusch_pagan``:
        Koenker's studentised LM statistic, dof and p-value of the squared standardised
        residual lengths regressed on the heteroscedasticity regressors;
        ``condition_number`` of the column-scaled normal (or design) matrix, ``vif`` per column
        (linear designs; NaN for the constant) or ``max_abs_param_correlation`` (Jacobians).
    """
    v = np.asarray(resid, float)
    w = np.asarray(weights, float)
    keep = w > 0
    v, w = v[keep], w[keep]
    a = np.asarray(design, float)[keep]
    basis = None
    if tangent_at is not None:
        basis = tangent_basis(np.asarray(tangent_at, float)[keep])
        v = np.einsum("nka,na->nk", basis, v)
    std = v * np.sqrt(w)[:, None]
    s0 = np.sqrt(np.mean(std**2))
    e = (std / s0).ravel() if s0 > 0 else std.ravel()
    rng = np.random.default_rng(seed)
    sub = e if e.size <= 5000 else rng.choice(e, 5000, replace=False)
    out = {"n": int(len(v))}
    if e.size >= 20:
        out["normality"] = {
            "dagostino_p": float(stats.normaltest(e).pvalue),
            "jarque_bera_p": float(stats.jarque_bera(e).pvalue),
            "shapiro_p": float(stats.shapiro(sub).pvalue),
            "skew": float(stats.skew(e)),
            "excess_kurtosis": float(stats.kurtosis(e)),
        }
    a2 = a.reshape(len(a), -1) if a.ndim == 3 else a
    hr = a2 if hetero_regressors is None else np.asarray(hetero_regressors, float)[keep]
    hr = hr[:, np.std(hr, axis=0) > 1e-12]
    e2 = np.sum(std**2, axis=1)
    if len(e2) > hr.shape[1] + 2 and hr.shape[1]:
        xm = np.column_stack([np.ones(len(e2)), hr])
        beta, *_ = np.linalg.lstsq(xm, e2, rcond=None)
        r2 = 1 - np.sum((e2 - xm @ beta) ** 2) / np.sum((e2 - e2.mean()) ** 2)
        lm = len(e2) * r2
        dof = int(np.linalg.matrix_rank(xm)) - 1
        out["breusch_pagan"] = {"lm": float(lm), "dof": dof, "p": float(stats.chi2.sf(lm, dof))}
    if a.ndim == 3:
        if basis is not None:
            a = np.einsum("nka,nam->nkm", basis, a)
        normal = np.einsum("nij,n,nik->jk", a, w, a)
        d = np.sqrt(np.diag(normal))
        out["condition_number"] = float(np.linalg.cond(normal / np.outer(d, d)))
        inv = np.linalg.inv(normal)
        dd = np.sqrt(np.diag(inv))
        corr = inv / np.outer(dd, dd)
        out["max_abs_param_correlation"] = float(np.max(np.abs(corr - np.eye(len(corr)))))
    elif a.shape[1] == 0:
        out["condition_number"] = 1.0
        out["vif"] = []
    else:
        aw = a * np.sqrt(w)[:, None]
        cn = np.linalg.norm(aw, axis=0)
        cn[cn == 0] = 1
        out["condition_number"] = float(np.linalg.cond(aw / cn))
        out["vif"] = [None if not np.isfinite(x) else float(x) for x in _vif(a, w)]
    return out
