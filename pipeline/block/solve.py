"""A block solved as a whole: the frames that do not belong isolated, the ties' noise
estimated, the joint fit of the rest.

:func:`solve_block` runs, in order: the overlap test (:func:`overlap_test`), the
leave-one-out orbit test
(:func:`pipeline.block.isolate.leave_one_out`); the joint fit of the frames kept, with the
tie points; one variance-component step for the ties (their matching noise is not known
beforehand: their sigma is scaled by the RMS of their normalised residuals when that is
outside 0.8-1.25, and the block refitted); the residual test of each frame in the block
(the worst frame failing it is isolated and the block refitted, while two or more frames
are left).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.block.adjust import BlockFit, BlockOptions, CraterTable, TieSet, adjust_block
from pipeline.block.isolate import Verdict, leave_one_out, residual_test

__all__ = ["BlockResult", "solve_block", "subset_ties", "overlap_test"]


@dataclass
class BlockResult:
    """What :func:`solve_block` found.

    Attributes
    ----------
    fit : BlockFit or None
        The joint fit of the frames kept (rows in the order of ``kept``); None when none is.
    kept : list of int
        Indices of the frames in the block.
    isolated : list of Verdict
        The frames left out, with their reasons, in the order they were found.
    ties : TieSet or None
        The ties the fit used (frames renumbered as rows of ``kept``).
    tie_sigma_px : float
        Their matching noise after the variance-component step, px (nan without ties).
    residual_p : dict
        Frame index -> p-value of its crater residuals in the block.
    """

    fit: BlockFit
    kept: list
    isolated: list = field(default_factory=list)
    ties: TieSet | None = None
    tie_sigma_px: float = float("nan")
    residual_p: dict = field(default_factory=dict)

    def row_of(self, index: int) -> int | None:
        """The fit's row of frame ``index``, None when it was isolated."""
        return self.kept.index(index) if index in self.kept else None


def subset_ties(ties: TieSet | None, kept: list) -> TieSet | None:
    """The observations of the frames ``kept`` (renumbered as rows of ``kept``), and only
    the points that two or more of them still see."""
    if ties is None or not len(ties.frame):
        return None
    row = {j: n for n, j in enumerate(kept)}
    obs = np.flatnonzero(np.isin(ties.frame, kept))
    counts = np.bincount(ties.point[obs], minlength=len(ties.X0))
    points = np.flatnonzero(counts >= 2)
    if not len(points):
        return None
    obs = obs[np.isin(ties.point[obs], points)]
    new_point = -np.ones(len(ties.X0), int)
    new_point[points] = np.arange(len(points))
    return TieSet(ties.X0[points], np.array([row[int(j)] for j in ties.frame[obs]], int),
                  new_point[ties.point[obs]], ties.uv[obs], ties.sigma_px[obs],
                  ties.sigma_h_km)


def overlap_test(frames, ties: TieSet | None) -> list[Verdict]:
    """The frames (of two or more) that share no crater and no tie point with another."""
    if len(frames) < 2:
        return []
    out = []
    for k, f in enumerate(frames):
        others = set().union(*(set(np.asarray(g.crater).tolist())
                               for j, g in enumerate(frames) if j != k))
        shared = len(set(np.asarray(f.crater).tolist()) & others)
        n_ties = 0
        if ties is not None and len(ties.frame):
            mine = set(ties.point[ties.frame == k].tolist())
            n_ties = len(mine & set(ties.point[ties.frame != k].tolist()))
        if shared == 0 and n_ties == 0:
            out.append(Verdict(k, "overlap", float("nan"), float("nan"), float("nan"),
                               "shares no crater and no tie point with the other frames"))
    return out


def solve_block(frames, craters: CraterTable, *, P_single, ties: TieSet | None = None,
                options: BlockOptions | None = None, alpha: float = 1e-4) -> BlockResult:
    """Isolate the frames that do not belong, then fit the rest jointly.

    Parameters
    ----------
    frames : sequence of BlockFrame
        Each starting at its single-frame fix, with its time.
    craters : CraterTable
    P_single : sequence of ndarray, shape (3, 3)
        Each frame's single-frame position covariance, km^2.
    ties : TieSet, optional
    options : BlockOptions, optional
    alpha : float, optional
        p-value threshold of both tests.

    Returns
    -------
    BlockResult
    """
    opt = options or BlockOptions()
    frames = list(frames)
    isolated = overlap_test(frames, ties)
    rest = [i for i in range(len(frames)) if i not in {v.index for v in isolated}]
    isolated += [replace(v, index=rest[v.index]) for v in leave_one_out(
        [frames[i] for i in rest], craters, options=opt, alpha=alpha,
        P_single=[P_single[i] for i in rest])]
    kept = [i for i in range(len(frames)) if i not in {v.index for v in isolated}]
    while True:
        if not kept:
            return BlockResult(None, [], isolated)
        sub = subset_ties(ties, kept)
        fit = adjust_block([frames[i] for i in kept], craters, ties=sub, options=opt)
        tie_sigma = float("nan")
        if sub is not None:
            z = fit.tie_residual_px / sub.sigma_px[:, None]
            factor = float(np.sqrt(np.mean(z ** 2)))
            if not 0.8 <= factor <= 1.25:
                sub = replace(sub, sigma_px=sub.sigma_px * factor)
                fit = adjust_block([frames[i] for i in kept], craters, ties=sub, options=opt)
            tie_sigma = float(np.median(sub.sigma_px))
        tests = residual_test(fit, [frames[i] for i in kept])
        residual_p = {kept[row]: p for row, _, _, p in tests}
        failing = [(p, row, c2, dof) for row, c2, dof, p in tests if p < alpha]
        if not failing or len(kept) <= 2:
            return BlockResult(fit, kept, isolated, sub, tie_sigma, residual_p)
        p, row, c2, dof = min(failing)
        k = kept[row]
        isolated.append(Verdict(k, "residuals", c2, p, float("nan"),
                                f"its craters do not fit the block (chi2 {c2:.1f} with {dof} "
                                f"dof, p = {p:.2g} < {alpha:g})"))
        kept.remove(k)
