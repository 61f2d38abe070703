"""The block of real frames: from their run folders' records to the solved block.

:func:`block_of_records` takes the frames read back (:mod:`pipeline.block.frames`), leaves
out those without an estimate (named with why), builds the crater table, matches each
frame with its next two in time on the corrected images for tie points
(:mod:`pipeline.block.ties`), and solves the block (:func:`pipeline.block.solve.solve_block`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.block.adjust import BlockOptions, CraterTable
from pipeline.block.frames import FrameRecord, crater_table
from pipeline.block.isolate import Verdict
from pipeline.block.solve import BlockResult, solve_block
from pipeline.block.ties import TieOptions, match_pair, tie_set

__all__ = ["BlockOutcome", "block_of_records", "tie_pairs"]


@dataclass
class BlockOutcome:
    """A solved block of real frames.

    Attributes
    ----------
    records : list of FrameRecord
        Every frame given, in time order.
    usable : list of int
        Records with an estimate (the block's frames, in this order).
    excluded : list of Verdict
        Records left out before the block (``index``: their record), test ``"input"``.
    result : BlockResult or None
        None when fewer than one record was usable. Its frame indices are positions in
        ``usable``.
    craters : CraterTable
    crater_ids : ndarray, shape (M,), object
    crater_rows : list of ndarray
        Each usable record's observations as table rows.
    tie_summary : list of dict
        Per matched pair (record indices ``a``, ``b``): keypoints, matches, ties kept.
    options, tie_options : BlockOptions, TieOptions
    alpha : float
    """

    records: list
    usable: list
    excluded: list
    result: BlockResult | None
    craters: CraterTable
    crater_ids: np.ndarray
    crater_rows: list
    tie_summary: list = field(default_factory=list)
    options: BlockOptions = field(default_factory=BlockOptions)
    tie_options: TieOptions = field(default_factory=TieOptions)
    alpha: float = 1e-4

    def record_row(self, record_index: int) -> int | None:
        """The block fit's row of a record, None when it is not in the block."""
        if record_index not in self.usable or self.result is None or self.result.fit is None:
            return None
        return self.result.row_of(self.usable.index(record_index))

    def verdict(self, record_index: int) -> Verdict | None:
        """Why a record is not in the block (None when it is)."""
        for v in self.excluded:
            if v.index == record_index:
                return v
        if self.result is not None and record_index in self.usable:
            k = self.usable.index(record_index)
            for v in self.result.isolated:
                if v.index == k:
                    return v
        return None


def tie_pairs(times_s, *, max_gap_s: float, reach: int = 2) -> list[tuple[int, int]]:
    """Pairs of frames to match: each with its next ``reach`` in time, ``max_gap_s`` apart
    at most per step (indices into ``times_s``)."""
    t = np.asarray(times_s, float)
    order = [int(i) for i in np.argsort(t, kind="stable")]
    out = []
    for n, a in enumerate(order):
        for m in range(n + 1, min(n + 1 + reach, len(order))):
            steps = np.diff(t[order[n:m + 1]])
            if np.all((steps > 0) & (steps <= max_gap_s)):
                out.append((a, order[m]))
    return out


def _corrected(record: FrameRecord, cache: dict):
    from pipeline.io.imageio import read_image

    if record.image_id not in cache:
        d = record.correct_dir
        img, _ = read_image(d / "corrected.tif")
        mask, _ = read_image(d / "mask.tif")
        with np.load(d / "mapping.npz", allow_pickle=False) as z:
            grid = {k: z[k] for k in ("grid_u", "grid_v", "raw_u", "raw_v")}
        cache[record.image_id] = (img, mask > 0, grid)
    return cache[record.image_id]


def block_of_records(records: list[FrameRecord], catalogue, dem, *,
                     options: BlockOptions | None = None,
                     tie_options: TieOptions | None = None, ties: bool = True,
                     alpha: float = 1e-4, source=None) -> BlockOutcome:
    """Solve the block of ``records``.

    Parameters
    ----------
    records : list of FrameRecord
    catalogue : pipeline.catalogue.catalogue.Catalogue
        The catalogue the fixes used.
    dem : object
        The DEM (``height_km``) the tie points start on.
    options : BlockOptions, optional
    tie_options : TieOptions, optional
    ties : bool, optional
        Match the corrected images for tie points.
    alpha : float, optional
        The isolation tests' p-value threshold.
    source : Path, optional
        Named in an error.

    Returns
    -------
    BlockOutcome
    """
    from pipeline.correct.correction import grid_corrected_to_raw

    opt = options or BlockOptions()
    topt = tie_options or TieOptions()
    records = sorted(records, key=lambda r: (r.time_s, r.image_id))
    excluded = [Verdict(i, "input", float("nan"), float("nan"), float("nan"),
                        f"no single-frame estimate ({r.why_not})")
                for i, r in enumerate(records) if r.estimate == "none"]
    usable = [i for i, r in enumerate(records) if r.estimate != "none"]
    table, ids, rows = crater_table([records[i] for i in usable], catalogue, source=source)
    if not usable:
        return BlockOutcome(records, usable, excluded, None, table, ids, rows, [], opt, topt,
                            alpha)
    frames = [records[i].block_frame(r) for i, r in zip(usable, rows, strict=True)]
    P_single = [records[i].P0 for i in usable]
    tieset, summary = None, []
    if ties and len(usable) > 1:
        cache: dict = {}
        pairs = []
        for a, b in tie_pairs([records[i].time_s for i in usable],
                              max_gap_s=opt.orbit_max_gap_s):
            ra, rb = records[usable[a]], records[usable[b]]
            if ra.correct_dir is None or rb.correct_dir is None:
                continue
            ia, ma, ga = _corrected(ra, cache)
            ib, mb, gb = _corrected(rb, cache)
            pm = match_pair(ia, ib, ma, mb, options=topt)
            pairs.append((a, b, grid_corrected_to_raw(pm.uv_a, ga),
                          grid_corrected_to_raw(pm.uv_b, gb)))
            summary.append({"a": usable[a], "b": usable[b], "keypoints": list(pm.n_keypoints),
                            "ratio_matches": pm.n_ratio, "ransac_inliers": pm.n_ransac})
        tieset, kept = tie_set(pairs, [f.camera for f in frames],
                               [(f.R0, f.C0) for f in frames], dem, options=topt)
        for s, k in zip(summary, kept, strict=True):
            s["ties"] = k["n_kept"]
    result = solve_block(frames, table, P_single=P_single, ties=tieset, options=opt,
                         alpha=alpha)
    return BlockOutcome(records, usable, excluded, result, table, ids, rows, summary, opt,
                        topt, alpha)
