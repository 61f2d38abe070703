"""Tests of pipeline.science.regression_diagnostics."""

from __future__ import annotations

import numpy as np

from pipeline.geometry.selenography import latlon_to_xyz
from pipeline.science.regression_diagnostics import diagnostics, tangent_basis


def test_diagnostics_detect_heteroscedasticity_and_collinearity():
    rng = np.random.default_rng(19)
    n = 2000
    d = rng.uniform(5, 100, n)
    design = np.column_stack([np.ones(n), rng.normal(size=n), rng.normal(size=n)])
    homo = diagnostics(rng.normal(0, 1, (n, 3)), np.ones(n), design,
                       hetero_regressors=np.log(d)[:, None])
    hetero = diagnostics(rng.normal(0, 1, (n, 3)) * (d / 50)[:, None], np.ones(n), design,
                         hetero_regressors=np.log(d)[:, None])
    assert homo["breusch_pagan"]["p"] > 1e-3
    assert hetero["breusch_pagan"]["p"] < 1e-10
    assert homo["normality"]["dagostino_p"] > 1e-3
    assert hetero["normality"]["dagostino_p"] < 1e-3  # a scale mixture has heavy tails
    coll = design.copy()
    coll[:, 2] = coll[:, 1] + rng.normal(0, 1e-3, n)
    dc = diagnostics(rng.normal(0, 1, (n, 3)), np.ones(n), coll)
    assert dc["condition_number"] > 100 * homo["condition_number"]
    assert dc["vif"][1] > 1e4 and dc["vif"][0] is None


def test_tangent_basis_and_radial_drop():
    x = latlon_to_xyz(np.array([0.0, 45.0, 89.9]), np.array([0.0, 90.0, -30.0]))
    b = tangent_basis(x)
    n = x / np.linalg.norm(x, axis=1, keepdims=True)
    assert np.allclose(np.einsum("nka,na->nk", b, n), 0, atol=1e-12)
    assert np.allclose(np.einsum("nka,nla->nkl", b, b), np.eye(2)[None], atol=1e-12)
    np.testing.assert_allclose(b[0, 0], [0, 1, 0], atol=1e-12)  # east at 0N 0E is +y
    np.testing.assert_allclose(b[0, 1], [0, 0, 1], atol=1e-12)  # north is +z
    rng = np.random.default_rng(1)
    xs = latlon_to_xyz(rng.uniform(-80, 80, 300), rng.uniform(-180, 180, 300))
    radial = xs / np.linalg.norm(xs, axis=1, keepdims=True) * 5.0  # pure radial residuals
    res = radial + 1e-3 * rng.normal(size=(300, 3))
    d = diagnostics(res, np.ones(300), np.ones((300, 1)), tangent_at=xs)
    assert d["n"] == 300 and "normality" in d
