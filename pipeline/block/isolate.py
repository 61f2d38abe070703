"""Frames that do not belong to a block: found, named with their reason, left out.

A frame whose single-frame fix is wrong for the strip (a wrong prior that identification
followed, another image under this image's sidecar, a wrong identification that passed its
own checks) would drag every frame it shares craters, tie points or the orbit with. Two
tests, each at ``alpha``:

* **leave one out, on the orbit** (three or more frames with times): the block without
  frame ``k`` (craters and orbit only) puts its two nearest frames in time where it puts
  them, and free fall from those two predicts where ``k`` was (:func:`predict_on_orbit`);
  ``k``'s own single-frame fix must agree under the two covariances summed (chi2, 3 dof).
  The frame with the largest statistic is isolated first, then the test runs again.
  Any two frames lie on some free-fall arc, so of three frames the one off the orbit cannot
  always be told: when two fail alike, all three are left out (their single-frame fixes
  stand);
* **overlap**: a frame that shares no crater and no tie point with the others (another
  image under this sidecar, a failed identification of other craters) is left out first;
* **its residuals in the block**: the frame's crater residuals, normalised, against chi2
  with ``2 N`` dof (a frame the others force off its own craters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2 as chi2_dist

from pipeline.block.adjust import (
    BlockFrame,
    BlockOptions,
    CraterTable,
    adjust_block,
    gravity_km_s2,
    predict_on_orbit,
)

__all__ = ["Verdict", "orbit_test", "leave_one_out", "residual_test"]


@dataclass(frozen=True)
class Verdict:
    """Why a frame was left out of the block (or the statistic it passed with).

    Attributes
    ----------
    index : int
        The frame's index in the block as given.
    test : str
        ``"orbit"``, ``"residuals"`` or ``"input"``.
    statistic : float
        The test's chi2 (``nan`` for ``"input"``).
    p_value : float
    distance_km : float
        For ``"orbit"``: the single-frame fix's distance from the prediction, km.
    reason : str
        One readable sentence.
    """

    index: int
    test: str
    statistic: float
    p_value: float
    distance_km: float
    reason: str


def _two_nearest(times, k, among):
    others = [j for j in among if j != k and np.isfinite(times[j])]
    if len(others) < 2:
        return None
    order = sorted(others, key=lambda j: (abs(times[j] - times[k]), j))
    a, b = order[0], order[1]
    if times[a] == times[b]:
        return None
    return a, b


def orbit_test(fit, sub_index: dict, times, k: int, C_single, P_single, *,
               options: BlockOptions):
    """Chi2 (3 dof) of frame ``k``'s single-frame centre against free fall from ``fit``.

    Parameters
    ----------
    fit : BlockFit
        A block without frame ``k``; ``sub_index`` maps a frame's index to its row in it.
    times : ndarray, shape (F,)
        All frames' times, s.
    k : int
    C_single : ndarray, shape (3,)
        Frame ``k``'s single-frame centre, ME km.
    P_single : ndarray, shape (3, 3)
        ... and its covariance, km^2.
    options : BlockOptions

    Returns
    -------
    (d2, distance_km) or None
        None when no two frames with other times are in ``fit``.
    """
    pair = _two_nearest(times, k, list(sub_index))
    if pair is None:
        return None
    a, b = pair
    ia, ib = sub_index[a], sub_index[b]
    Cp, (La, Lb) = predict_on_orbit(fit.C[ia], fit.C[ib], times[a], times[b], times[k],
                                    gm_km3_s2=options.gm_km3_s2)
    Paa, Pbb = fit.position_cov(ia), fit.position_cov(ib)
    Pab = fit.cov[6 * ia + 3:6 * ia + 6, 6 * ib + 3:6 * ib + 6]
    P = La ** 2 * Paa + Lb ** 2 * Pbb + La * Lb * (Pab + Pab.T)
    # what constant gravity leaves out: its change over the interval (the jerk, g omega)
    g = np.linalg.norm(gravity_km_s2(fit.C[ia], gm_km3_s2=options.gm_km3_s2))
    omega = np.sqrt(g / np.linalg.norm(fit.C[ia]))
    da, db = abs(times[k] - times[a]), abs(times[k] - times[b])
    model = g * omega * da * db * (da + db) / 6.0
    P = P + (options.orbit_sigma_km ** 2 + model ** 2) * np.eye(3) + np.asarray(P_single)
    e = np.asarray(C_single, float) - Cp
    return float(e @ np.linalg.solve(P, e)), float(np.linalg.norm(e))


def leave_one_out(frames, craters: CraterTable, *, options: BlockOptions,
                  alpha: float = 1e-4, P_single=None) -> list[Verdict]:
    """The frames the orbit test isolates, worst first, one at a time.

    Parameters
    ----------
    frames : sequence of BlockFrame
        With their single-frame fixes as ``R0``, ``C0`` and their ``time_s``.
    craters : CraterTable
    options : BlockOptions
    alpha : float, optional
        The test's p-value threshold.
    P_single : sequence of ndarray (3, 3)
        Each frame's single-frame position covariance, km^2.

    Returns
    -------
    list of Verdict
        Only the isolated frames.
    """
    times = np.array([np.nan if f.time_s is None else float(f.time_s) for f in frames])
    active = [i for i in range(len(frames))]
    out = []
    while sum(np.isfinite(times[active])) >= 3:
        stats = []
        for k in active:
            if not np.isfinite(times[k]):
                continue
            rest = [j for j in active if j != k]
            fit = adjust_block([frames[j] for j in rest], craters, options=options)
            res = orbit_test(fit, {j: n for n, j in enumerate(rest)}, times, k,
                             frames[k].C0, P_single[k], options=options)
            if res is not None:
                stats.append((k, *res))
        if not stats:
            break
        stats.sort(key=lambda x: -x[1])
        k, d2, dist = stats[0]
        p = float(chi2_dist.sf(d2, 3))
        if p >= alpha:
            break
        timed = [j for j in active if np.isfinite(times[j])]
        if len(timed) == 3 and stats[1][1] > d2 / 2 and chi2_dist.sf(stats[1][1], 3) < alpha:
            # any two frames lie on some free-fall arc: with three, the one off it cannot be
            # told when two of them fail alike, so none of the three is taken
            for j, dj, dist_j in stats:
                pj = float(chi2_dist.sf(dj, 3))
                out.append(Verdict(j, "orbit", dj, pj, dist_j,
                                   "the three frames' fixes are not on one orbit (m "
                                   f"{np.sqrt(dj):.1f} for this one, p = {pj:.2g}) and three "
                                   "cannot tell which one is off"))
            break
        out.append(Verdict(k, "orbit", d2, p, dist,
                           f"off the others' orbit: its fix lies {dist:.2f} km from where "
                           f"free fall from its neighbours puts it (m {np.sqrt(d2):.1f}, "
                           f"p = {p:.2g} < {alpha:g})"))
        active.remove(k)
    return out


def residual_test(fit, frames: list[BlockFrame]) -> list[tuple]:
    """Each frame's crater residuals in the block against chi2 with ``2 N`` dof.

    Returns
    -------
    list of (row, chi2, dof, p_value)
        One per frame with craters, in the order of ``frames``.
    """
    out = []
    for i in range(len(frames)):
        r = fit.crater_normalised[i]
        if not len(r):
            continue
        c2 = float(np.sum(r ** 2))
        dof = 2 * len(r)
        out.append((i, c2, dof, float(chi2_dist.sf(c2, dof))))
    return out
