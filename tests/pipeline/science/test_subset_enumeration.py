"""Tests of pipeline.science.subset_enumeration (the seed's floating-model term enumeration)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz
from pipeline.science.subset_enumeration import (
    choose_subsets,
    cv_subset_rms,
    enumerate_subsets,
    fold_ids,
    naive_subset_rss,
)
from pipeline.science.transform import poly_features, poly_terms


def _sphere_points(n, rng):
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
    return latlon_to_xyz(lat, rng.uniform(-180, 180, n))




def test_enumeration_matches_naive_lstsq():
    rng = np.random.default_rng(3)
    n, t = 300, 10
    phi = rng.normal(size=(n, t))
    z = phi[:, [0, 3]] @ np.array([[1.0, 0.5, 0], [0, -2.0, 1.0]]) + rng.normal(0, 0.1, (n, 3))
    w = rng.uniform(0.5, 2.0, n)
    sc = enumerate_subsets(phi, z, weights=w)
    assert len(sc.masks) == 2**t and len(np.unique(sc.masks)) == 2**t
    assert np.array_equal(np.sort(sc.size), np.sort([bin(m).count("1") for m in sc.masks]))
    naive = naive_subset_rss(phi, z, sc.masks, weights=w)
    assert not sc.collinear.any()
    np.testing.assert_allclose(sc.rss, naive, rtol=1e-9)
    # the true subset of column 2 of z is {3}: BIC finds it (a chance extra term at most),
    # the least RSS is the full set
    best = sc.subset(int(np.argmin(sc.bic()[:, 2]))).tolist()
    assert 3 in best and len(best) <= 2
    assert len(sc.subset(int(np.argmin(sc.rss[:, 2])))) == t


def test_enumeration_flags_sphere_collinearity():
    rng = np.random.default_rng(4)
    y = _sphere_points(400, rng)
    phi = poly_features(y / R_MOON_KM, degree=2)  # x2 + y2 + z2 = 1 exactly
    z = rng.normal(size=(400, 3))
    sc = enumerate_subsets(phi, z)
    names = poly_terms(2)
    bad = sum(1 << names.index(k) for k in ("1", "x2", "y2", "z2"))
    i = int(np.flatnonzero(sc.masks == bad)[0])
    assert sc.collinear[i] and np.all(np.isinf(sc.rss[i]))
    # every flagged subset holds the four collinear terms; the others agree with lstsq
    assert np.all((sc.masks[sc.collinear] & bad) == bad)
    ok = np.flatnonzero(~sc.collinear)[::7]
    np.testing.assert_allclose(sc.rss[ok], naive_subset_rss(phi, z, sc.masks[ok]), rtol=1e-7)


def test_cv_from_gram_equals_explicit_kfold():
    rng = np.random.default_rng(5)
    n = 200
    phi = np.column_stack([np.ones(n), rng.normal(size=(n, 3))])
    zc = phi @ np.array([0.3, 1.0, 0.0, -0.5]) + rng.normal(0, 0.2, n)
    w = rng.uniform(0.5, 1.5, n)
    subset = np.array([0, 1, 3])
    got = cv_subset_rms(phi, zc, [subset], weights=w, k=4, seed=9)[0]
    folds = np.random.default_rng(9).permutation(np.arange(n) % 4)
    sse = 0.0
    for f in range(4):
        tr, te = folds != f, folds == f
        sw = np.sqrt(w[tr])
        beta = np.linalg.lstsq(phi[tr][:, subset] * sw[:, None], zc[tr] * sw, rcond=None)[0]
        sse += np.sum(w[te] * (zc[te] - phi[te][:, subset] @ beta) ** 2)
    assert got == pytest.approx(np.sqrt(sse / w.sum()), rel=1e-9)


def test_choose_subsets_criteria():
    rng = np.random.default_rng(6)
    n = 500
    phi = np.column_stack([np.ones(n), rng.normal(size=(n, 5))])
    z = np.column_stack([phi[:, 1] * 2 + rng.normal(0, 0.1, n),
                         phi[:, 0] - phi[:, 4] + rng.normal(0, 0.1, n),
                         rng.normal(0, 0.1, n)])
    sc = enumerate_subsets(phi, z)
    for crit in ("bic", "aic", "cv"):
        ch = choose_subsets(sc, phi, z, np.ones(n), criterion=crit)
        assert {1} <= set(ch[0].tolist()) and {0, 4} <= set(ch[1].tolist())
    full = choose_subsets(sc, phi, z, np.ones(n), criterion="rms")
    assert all(len(c) == 6 for c in full)
    with pytest.raises(ValueError):
        choose_subsets(sc, phi, z, np.ones(n), criterion="adjr2")


def test_fold_ids_are_balanced_seeded_and_need_two_to_n_folds():
    f = fold_ids(10, 3, 0)
    assert sorted(np.bincount(f).tolist()) == [3, 3, 4]
    np.testing.assert_array_equal(f, fold_ids(10, 3, 0))
    for k in (0, 1, 11):
        with pytest.raises(ValueError, match="needs 2 <= folds <= 10"):
            fold_ids(10, k, 0)
