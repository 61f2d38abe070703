"""pipeline.core.chisquare against scipy.stats.chi2, whose values it must reproduce."""

from __future__ import annotations

import numpy as np
from scipy import stats

from pipeline.core.chisquare import chi2_isf, chi2_sf


def test_chi2_tails_equal_scipy_stats():
    x = np.r_[np.linspace(0.0, 60.0, 601), 1e-12, 200.0, np.inf]
    for dof in (1, 2, 3, 5, 44):
        np.testing.assert_array_equal(chi2_sf(x, dof), stats.chi2.sf(x, dof))
    for alpha in (1e-6, 1e-4, 1e-3, 0.01, 0.05, 0.5):
        for dof in (2, 3):
            assert chi2_isf(alpha, dof) == stats.chi2.isf(alpha, dof)
            assert np.isclose(chi2_sf(chi2_isf(alpha, dof), dof), alpha, rtol=1e-12)
    # below the support the tail is whole, as in scipy.stats (scipy.special alone gives NaN)
    assert chi2_sf(-1e-15, 3) == 1.0 == stats.chi2.sf(-1e-15, 3)
    assert np.isnan(chi2_sf(np.nan, 2))
    np.testing.assert_array_equal(chi2_sf([4.0, 9.0], [2, 3]), stats.chi2.sf([4.0, 9.0], [2, 3]))
