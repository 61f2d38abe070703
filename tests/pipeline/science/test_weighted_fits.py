"""Weighted least squares of pipeline.science.transform against the normal equations solved in
the test, with weights that differ by a factor 400 (issue 31: every earlier transform test
fitted with equal weights, so a fit that ignored its weights passed them all)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.science.transform import fit_affine, fit_linear

R_KM = 1737.4  # the sphere the polynomial's unit u = Y / R refers to (docs/catalogue-science.md)


def _scene(seed=3, n=300):
    """Source points on a patch of the sphere; reference = an affine map of them plus noise of
    0.05 km on the good half (weight 400) and 1 km with a 2 km bias on the poor half
    (weight 1): a fit that ignores the weights is pulled ~1 km off."""
    rng = np.random.default_rng(seed)
    lat = np.radians(rng.uniform(-30, 30, n))
    lon = np.radians(rng.uniform(-40, 40, n))
    y = R_KM * np.column_stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon),
                                np.sin(lat)])
    A = np.array([[1.0 + 2e-4, -3e-4, 1e-4], [2e-4, 1.0 - 1e-4, 5e-4], [-1e-4, 4e-4, 1.0]])
    x0 = np.array([0.4, -0.7, 0.25])
    good = np.arange(n) % 2 == 0
    sigma = np.where(good, 0.05, 1.0)
    x = y @ A.T + x0 + rng.normal(0, 1, (n, 3)) * sigma[:, None]
    x[~good] += [2.0, -2.0, 1.0]
    w = 1.0 / sigma**2
    return y, x, w / w.mean(), A, x0


def _hand_wls(y, x, w):
    """``X - Y = c0 + C (Y / R)`` per coordinate by the weighted normal equations
    ``(M^T W M) b = M^T W z``; returns ``A = I + C / R``, ``X0 = c0``, their sigmas and s0."""
    u = y / R_KM
    M = np.column_stack([np.ones(len(y)), u[:, 0], u[:, 1], u[:, 2]])
    N = M.T @ (M * w[:, None])
    Ninv = np.linalg.inv(N)
    A, x0, sA, sx0, s0 = np.eye(3), np.zeros(3), np.zeros((3, 3)), np.zeros(3), np.zeros(3)
    for c in range(3):
        z = x[:, c] - y[:, c]
        b = np.linalg.solve(N, M.T @ (w * z))
        r = z - M @ b
        s0[c] = np.sqrt(np.sum(w * r**2) / (len(y) - 4))
        sig = s0[c] * np.sqrt(np.diag(Ninv))
        A[c] += b[1:] / R_KM
        x0[c] = b[0]
        sA[c] = sig[1:] / R_KM
        sx0[c] = sig[0]
    return A, x0, sA, sx0, s0


def test_fit_linear_equals_the_weighted_normal_equations():
    y, x, w, _, _ = _scene()
    fit = fit_linear(y, x, degree=1, weights=w, robust="none")
    A, x0, sA, sx0 = fit.affine()
    hA, hx0, hsA, hsx0, hs0 = _hand_wls(y, x, w)
    np.testing.assert_allclose(x0, hx0, rtol=0, atol=1e-7)
    np.testing.assert_allclose(A, hA, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fit.s0, hs0, rtol=1e-7)
    np.testing.assert_allclose(sx0, hsx0, rtol=1e-6)
    np.testing.assert_allclose(sA, hsA, rtol=1e-6)
    # the weights matter here: the unweighted solution is far from the weighted one
    uA, ux0, *_ = _hand_wls(y, x, np.ones(len(y)))
    assert np.max(np.abs(ux0 - hx0)) > 0.5


def test_fit_linear_on_a_term_subset_equals_the_weighted_normal_equations():
    """Degree 2 with the x coordinate on {1} only and the others on all terms: the x offset
    is the weighted mean of the differences."""
    y, x, w, _, _ = _scene(seed=4)
    fit = fit_linear(y, x, degree=2, subsets=[[0], list(range(10)), list(range(10))],
                     weights=w, robust="none")
    z = x[:, 0] - y[:, 0]
    assert fit.coef[0][0] == pytest.approx(np.sum(w * z) / np.sum(w), abs=1e-9)
    # prediction at new points: order-free comparison with a hand degree-2 basis
    u = y / R_KM

    def basis(uu):
        cols = [np.ones(len(uu))]
        cols += [uu[:, i] for i in range(3)]
        cols += [uu[:, i] * uu[:, j] for i in range(3) for j in range(i, 3)]
        return np.column_stack(cols)

    M = basis(u)
    y_new = y[:5] * 1.001
    for c in (1, 2):
        b = np.linalg.lstsq(M * np.sqrt(w)[:, None], (x[:, c] - y[:, c]) * np.sqrt(w),
                            rcond=None)[0]
        np.testing.assert_allclose(fit.apply(y_new)[:, c], y_new[:, c] + basis(y_new / R_KM) @ b,
                                   atol=1e-6)


def test_fit_affine_equals_the_weighted_normal_equations():
    y, x, w, _, _ = _scene(seed=5)
    A, x0, sA, sx0 = fit_affine(y, x, weights=w, robust="none").affine()
    hA, hx0, hsA, hsx0, hs0 = _hand_wls(y, x, w)
    np.testing.assert_allclose(x0, hx0, atol=1e-7)
    np.testing.assert_allclose(A, hA, atol=1e-10)
    # fit_affine pools one s0 over the three coordinates: 3n - 12 dof, each coordinate's
    # weighted sum of squares s0_c^2 (n - 4), so s0^2 = mean(s0_c^2)
    pooled = np.sqrt(np.mean(hs0**2))
    np.testing.assert_allclose(sx0, pooled * hsx0 / hs0, rtol=1e-6)
    np.testing.assert_allclose(sA, pooled * hsA / hs0[:, None], rtol=1e-6)


def test_weighted_fit_recovers_the_truth_that_an_unweighted_one_misses():
    """Independent of any oracle's algebra: with the weights the fitted map lies within
    0.03 km of the true one over the patch (the good half's 0.05 km noise, 150 points), and
    the offset within 4 of its sigmas; the poor half's 2 km bias pulls an equal-weight fit
    about 1 km away."""
    y, x, w, A_true, x0_true = _scene(seed=6)
    truth = y @ A_true.T + x0_true
    fit = fit_linear(y, x, degree=1, weights=w, robust="none")
    _, x0, _, sx0 = fit.affine()
    assert np.all(np.abs(x0 - x0_true) < 4 * sx0)
    assert np.sqrt(np.mean((fit.apply(y) - truth) ** 2)) < 0.03
    unweighted = fit_linear(y, x, degree=1, robust="none")
    assert np.sqrt(np.mean((unweighted.apply(y) - truth) ** 2)) > 0.5


def _hand_huber_irls(y, x, w0, *, max_iter=10):
    """Huber IRLS as the module documents it, written here: per coordinate WLS on
    (1, u) with weights w; factors min(1, 3 / t) of t = |v| sqrt(P) / s, s = median(|v|
    sqrt(P)) / median(chi_3); stop when no weight moves by 1e-4 of the largest prior one."""
    from scipy import stats

    u = y / R_KM
    M = np.column_stack([np.ones(len(y)), u])
    z = x - y

    def solve(w):
        N = M.T @ (M * w[:, None])
        b = np.linalg.solve(N, M.T @ (z * w[:, None]))
        return b, z - M @ b

    w = w0.copy()
    n_iter = 0
    for n_iter in range(1, max_iter + 1):  # noqa: B007
        _, res = solve(w)
        t = np.linalg.norm(res, axis=1) * np.sqrt(w0)
        t = t / (np.median(t) / stats.chi(3).median())
        w_new = w0 * np.minimum(1.0, 3.0 / np.maximum(t, 1e-300))
        done = np.max(np.abs(w_new - w)) < 1e-4 * np.max(w0)
        w = w_new
        if done:
            break
    b, _ = solve(w)
    return b, w, n_iter


def test_the_robust_reweighting_equals_a_hand_written_huber_irls():
    y, x, w, _, _ = _scene(seed=8)
    x = x.copy()
    x[[3, 10, 40]] += [[30.0, 0, 0], [0, -25.0, 0], [0, 0, 40.0]]  # mismatches
    fit = fit_linear(y, x, degree=1, weights=w, robust="huber")
    b, w_hand, n_hand = _hand_huber_irls(y, x, w)
    assert fit.n_iter == n_hand and 2 <= n_hand < 10
    np.testing.assert_allclose(fit.weights, w_hand, rtol=1e-9, atol=1e-12)
    A, x0, _, _ = fit.affine()
    np.testing.assert_allclose(x0, b[0], atol=1e-7)
    np.testing.assert_allclose((A - np.eye(3)) * R_KM, b[1:].T, atol=1e-6)
    assert np.all(fit.weights[[3, 10, 40]] < 0.2 * w[[3, 10, 40]])  # the mismatches
    # one iteration at most, and none without reweighting
    assert fit_linear(y, x, degree=1, weights=w, robust="huber", max_iter=1).n_iter == 1
    _, _, n1 = _hand_huber_irls(y, x, w, max_iter=1)
    assert n1 == 1
    assert fit_linear(y, x, degree=1, weights=w, robust="none").n_iter == 1
