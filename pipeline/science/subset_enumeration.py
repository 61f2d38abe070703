"""Full enumeration of the term subsets of a linear regression (the seed's "floating" model).

The seed (Andreev & Nefedyev 2020, section 3) finds, for each coordinate, "the optimal
structure of the regression model" by full enumeration of the members of a polynomial
expansion. With T candidate terms there are 2^T subsets (about a million for the 20 monomials of
degree <= 3 in x, y, z); :func:`enumerate_subsets` scores all of them in well under a second from
one Gram matrix (see its Notes), :func:`cv_subset_rms` cross-validates chosen subsets from Gram
matrices, :func:`choose_subsets` picks one subset per response by RMS, AIC, BIC or CV, and
:func:`naive_subset_rss` is the one-least-squares-per-subset reference
(``bench/bench_enumeration.py`` compares them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "SubsetScores",
    "enumerate_subsets",
    "naive_subset_rss",
    "cv_subset_rms",
    "choose_subsets",
    "fold_ids",
]




@dataclass
class SubsetScores:
    """Scores of every term subset, per coordinate (result of :func:`enumerate_subsets`).

    Attributes
    ----------
    masks : ndarray of uint32, shape (S,)
        Bit j set when term j is in the subset; S = 2^T.
    size : ndarray of int, shape (S,)
        Number of terms.
    rss : ndarray, shape (S, 3)
        Weighted residual sum of squares per coordinate (inf for collinear subsets).
    collinear : ndarray of bool, shape (S,)
        A term's tolerance (1 - R^2 on the preceding terms) fell below ``tol``.
    n : float
        Number of observations (points with non-zero weight).
    """

    masks: np.ndarray
    size: np.ndarray
    rss: np.ndarray
    collinear: np.ndarray
    n: float

    def aic(self) -> np.ndarray:
        """``n ln(RSS / n) + 2 k`` per subset and coordinate, shape (S, 3)."""
        with np.errstate(divide="ignore"):
            return self.n * np.log(self.rss / self.n) + 2 * self.size[:, None]

    def bic(self) -> np.ndarray:
        """``n ln(RSS / n) + k ln n``, shape (S, 3)."""
        with np.errstate(divide="ignore"):
            return self.n * np.log(self.rss / self.n) + self.size[:, None] * np.log(self.n)

    def subset(self, index: int) -> np.ndarray:
        """Term indices of subset number ``index``."""
        m = int(self.masks[index])
        return np.array([j for j in range(32) if m >> j & 1], dtype=int)


def _gram(phi, z, w):
    aug = np.concatenate([phi, z], axis=1)
    return (aug * w[:, None]).T @ aug


def enumerate_subsets(phi, z, *, weights=None, tol: float = 1e-9,
                      chunk: int = 32768) -> SubsetScores:
    """Weighted RSS of every subset of the columns of ``phi``, for each column of ``z``.

    Parameters
    ----------
    phi : array_like, shape (N, T)
        Candidate regressors (T <= 24; 2^T subsets).
    z : array_like, shape (N, C)
        Responses (C coordinates, fitted separately but in one pass).
    weights : array_like, shape (N,), optional
        Weights P.
    tol : float
        Smallest tolerance (1 - R^2 of a term regressed on the preceding terms of the subset,
        weighted) for a subset to be kept; below it the subset is marked collinear.
    chunk : int
        Largest number of nodes updated in one numpy operation.

    Returns
    -------
    SubsetScores

    Notes
    -----
    The augmented Gram matrix ``G = [Phi Z]^T P [Phi Z]`` is formed once (O(N T^2)). The
    subsets are the nodes of a tree (a subset's parent is the subset without its largest
    term); each node stores the Schur complement of ``G`` after eliminating its terms
    (symmetric Gaussian elimination = Cholesky, one pivot per term), restricted to the terms
    larger than its largest one, l, and the C responses: a (T - 1 - l + C)^2 matrix. A child
    is its parent with one more pivot (a rank-1 update), so a subset costs
    O((T - l + C)^2), typically a few dozen flops, instead of the O(N k^2) of a least-squares
    solve.
    The trailing C x C block is the residual cross-product matrix: its diagonal is each
    response's RSS. A pivot divided by the term's original diagonal is the term's tolerance
    (1 - R^2 on the terms already in); below ``tol`` the subset and its descendants are
    flagged collinear. The tree is expanded breadth first, the nodes of a level grouped by
    their largest term and each group updated by one numpy operation per candidate term:
    O(T^3) numpy calls, no Python loop over subsets.
    """
    phi = np.asarray(phi, float)
    z = np.asarray(z, float)
    if z.ndim == 1:
        z = z[:, None]
    if phi.ndim != 2 or z.ndim != 2 or len(phi) != len(z):
        raise ValueError(f"phi (N, T) and z (N, C) must share N, got {phi.shape}, {z.shape}")
    n_terms, n_out = phi.shape[1], z.shape[1]
    if n_terms > 24:
        raise ValueError(f"{n_terms} terms: 2^{n_terms} subsets is too many")
    w = np.ones(len(phi)) if weights is None else np.asarray(weights, float)
    if w.shape != (len(phi),):
        raise ValueError("weights must have shape (N,)")
    g = _gram(phi, z, w)
    diag0 = np.diag(g)[:n_terms].copy()
    diag0[diag0 <= 0] = np.inf  # an all-zero column is collinear with anything
    bits = np.uint32(1) << np.arange(n_terms, dtype=np.uint32)
    masks_all, size_all, rss_all, bad_all = [], [], [], []
    # groups of the current level by largest term l: Schur complements over the terms > l
    # and the responses, shape (n, T - 1 - l + C, T - 1 - l + C); the root is l = -1
    groups = {-1: (g[None], np.zeros(1, np.uint32), np.zeros(1, bool))}
    level = 0
    while groups:
        for sch, mask, bad in groups.values():
            masks_all.append(mask)
            size_all.append(np.full(len(mask), level))
            rss_all.append(np.einsum("bii->bi", sch[:, -n_out:, -n_out:]).copy())
            bad_all.append(bad)
        children: dict[int, list] = {}
        for l_par, (sch, mask, bad) in groups.items():
            for j in range(l_par + 1, n_terms):
                sj = j - l_par - 1
                for c0 in range(0, len(mask), chunk):
                    par = sch[c0:c0 + chunk]
                    pv = par[:, sj, sj]
                    nb = bad[c0:c0 + chunk] | ~(pv / diag0[j] > tol)
                    pv = np.where(nb, np.inf, pv)
                    colv = par[:, sj + 1:, sj] / pv[:, None]
                    child = par[:, sj + 1:, sj + 1:] - colv[:, :, None] * par[:, sj, None, sj + 1:]
                    children.setdefault(j, []).append((child, mask[c0:c0 + chunk] | bits[j], nb))
        groups = {j: (np.concatenate([c[0] for c in lst]), np.concatenate([c[1] for c in lst]),
                      np.concatenate([c[2] for c in lst])) for j, lst in children.items()}
        level += 1
    rss = np.concatenate(rss_all)
    col = np.concatenate(bad_all)
    rss[col] = np.inf
    rss[rss <= 0] = np.inf
    return SubsetScores(np.concatenate(masks_all), np.concatenate(size_all), rss, col,
                        float(np.count_nonzero(w)))


def naive_subset_rss(phi, z, masks, *, weights=None) -> np.ndarray:
    """Reference implementation: one weighted ``numpy.linalg.lstsq`` per subset.

    Parameters
    ----------
    phi : array_like, shape (N, T)
    z : array_like, shape (N, C)
    masks : array_like of int, shape (S,)
        Subsets as bit masks.
    weights : array_like, shape (N,), optional

    Returns
    -------
    ndarray, shape (S, C)
        Weighted RSS per subset and response.
    """
    phi = np.asarray(phi, float)
    z = np.asarray(z, float)
    if z.ndim == 1:
        z = z[:, None]
    w = np.ones(len(phi)) if weights is None else np.asarray(weights, float)
    sw = np.sqrt(w)
    a_all = phi * sw[:, None]
    b = z * sw[:, None]
    out = np.empty((len(masks), z.shape[1]))
    for i, m in enumerate(np.asarray(masks)):
        cols = [j for j in range(phi.shape[1]) if int(m) >> j & 1]
        if not cols:
            out[i] = np.sum(b**2, axis=0)
            continue
        beta, *_ = np.linalg.lstsq(a_all[:, cols], b, rcond=None)
        out[i] = np.sum((b - a_all[:, cols] @ beta) ** 2, axis=0)
    return out


def fold_ids(n: int, k: int, seed: int) -> np.ndarray:
    """The fold (0..k-1) of each of ``n`` points, shuffled with ``seed``; ValueError unless
    ``2 <= k <= n``."""
    if not 2 <= k <= n:
        raise ValueError(f"cross-validation needs 2 <= folds <= {n} (the points), got {k}")
    rng = np.random.default_rng(seed)
    return rng.permutation(np.arange(n) % k)


def cv_subset_rms(phi, z, subsets, *, weights=None, k: int = 5, seed: int = 0) -> np.ndarray:
    """K-fold cross-validated weighted RMS of given term subsets, from Gram matrices.

    Parameters
    ----------
    phi : array_like, shape (N, T)
    z : array_like, shape (N,)
        One response.
    subsets : sequence of index arrays
        Candidate subsets.
    weights : array_like, shape (N,), optional
    k : int
        Number of folds.
    seed : int
        Seed of the fold assignment.

    Returns
    -------
    ndarray, shape (len(subsets),)
        ``sqrt(sum_folds SSE_test / sum P)`` where each fold's SSE is computed from the
        fold's Gram matrix and the coefficients fitted on the other folds.
    """
    phi = np.asarray(phi, float)
    z = np.asarray(z, float)
    w = np.ones(len(phi)) if weights is None else np.asarray(weights, float)
    folds = fold_ids(len(phi), k, seed)
    grams = [_gram(phi[folds == f], z[folds == f, None], w[folds == f]) for f in range(k)]
    total = sum(grams)
    t = phi.shape[1]
    out = np.empty(len(subsets))
    for i, s in enumerate(subsets):
        s = np.asarray(s, int)
        sse = 0.0
        for gf in grams:
            gt = total - gf
            if len(s):
                beta = np.linalg.lstsq(gt[np.ix_(s, s)], gt[s, t], rcond=None)[0]
                sse += gf[t, t] - 2 * beta @ gf[s, t] + beta @ gf[np.ix_(s, s)] @ beta
            else:
                sse += gf[t, t]
        out[i] = np.sqrt(max(sse, 0.0) / w.sum())
    return out



def choose_subsets(scores: SubsetScores, phi, z, w, *, criterion: str = "bic", k: int = 5,
                   seed: int = 0, n_candidates: int = 40) -> list[np.ndarray]:
    """Pick one term subset per coordinate from enumerated scores.

    Parameters
    ----------
    scores : SubsetScores
    phi, z, w : arrays
        Design (N, T), responses (N, 3) and weights (N,) the scores came from.
    criterion : {"bic", "aic", "cv", "rms"}
        ``rms`` takes the least RMS (the full model, up to collinearity), ``bic``/``aic`` the
        least criterion; ``cv`` evaluates the ``n_candidates`` best subsets by BIC plus the
        best subset of each size by RSS with K-fold CV and keeps the least CV RMS.
    k, seed : int
        CV folds and seed.

    Returns
    -------
    list of 3 ndarray of int
    """
    out = []
    for c in range(scores.rss.shape[1]):
        if criterion == "rms":
            score = scores.rss[:, c]
        elif criterion == "aic":
            score = scores.aic()[:, c]
        elif criterion in ("bic", "cv"):
            score = scores.bic()[:, c]
        else:
            raise ValueError(f"criterion must be bic, aic, cv or rms, got {criterion!r}")
        if criterion != "cv":
            out.append(scores.subset(int(np.argmin(score))))
            continue
        cand = set(np.argsort(score)[:n_candidates].tolist())
        for kk in np.unique(scores.size):
            sel = np.flatnonzero(scores.size == kk)
            cand.add(int(sel[np.argmin(scores.rss[sel, c])]))
        cand = sorted(cand)
        subs = [scores.subset(i) for i in cand]
        cv = cv_subset_rms(phi, z[:, c], subs, weights=w, k=k, seed=seed)
        out.append(subs[int(np.argmin(cv))])
    return out
