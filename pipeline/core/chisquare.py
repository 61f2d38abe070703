"""Chi-square tail probabilities, from :mod:`scipy.special`.

The same values as ``scipy.stats.chi2.sf`` / ``.isf`` (which call these functions), without
importing :mod:`scipy.stats`: its import costs 0.4-0.6 s in every process (it builds the
docstrings of a hundred distributions), more than a stage like ``resect`` takes.
"""

from __future__ import annotations

import numpy as np
from scipy.special import chdtrc, chdtri

__all__ = ["chi2_sf", "chi2_isf"]


def chi2_sf(x, dof):
    """Survival function ``P(X > x)`` of a chi-square variable with ``dof`` degrees of freedom.

    Parameters
    ----------
    x : float or array_like
        Values (a squared Mahalanobis distance, a chi2 sum); <= 0 gives 1, NaN gives NaN.
    dof : float or array_like
        Degrees of freedom, > 0 (broadcast against ``x``).

    Returns
    -------
    float or ndarray
        The p-value(s), ``scipy.stats.chi2.sf(x, dof)``.
    """
    return chdtrc(dof, np.maximum(np.asarray(x, dtype=float), 0.0))


def chi2_isf(alpha, dof):
    """Inverse survival function: the ``x`` with ``P(X > x) = alpha``, chi-square ``dof``.

    Parameters
    ----------
    alpha : float or array_like
        Tail probability, in (0, 1).
    dof : float or array_like
        Degrees of freedom, > 0.

    Returns
    -------
    float or ndarray
        ``scipy.stats.chi2.isf(alpha, dof)``: the gate a squared distance is tested against.
    """
    return chdtri(dof, alpha)
