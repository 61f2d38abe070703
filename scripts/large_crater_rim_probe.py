"""How much rim the large real craters show: the rim fit seeded at their true centre and size.

For AS15-M-0297 and 0298, stage ``correct`` runs on the sample frame; then the detector's own
rim fit (``pipeline.detect.crater_detection``, the private ``_fit_rims`` of ``detect_craters``, on
the same pyramid) is started at every catalogue crater of 80 px and more, projected with the
WAC-reference pose (``sample_images/*.wac_reference.json``), and the rim evidence it finds is
printed: the share of the judged rays whose Sun-consistent edge lies within 12 % of the
fitted radius (``agreement``), the smaller of that share over the Sun-side and the far half
(``balance``) and the edge contrast over the frame's median gradient. The template and vote
features of a real candidate are not known at a seeded centre, so no confidence is printed.
``--rim-level-rmax 12`` runs the fit one pyramid level coarser (docs/detect.md, "Where it
falls short"). About 10 s.

    python scripts/large_crater_rim_probe.py [--rim-level-rmax 24]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_detect import real_truth  # noqa: E402
from bench_fix import _latest  # noqa: E402

import pipeline.detect.crater_detection as cd  # noqa: E402
from pipeline.io.imageio import read_image  # noqa: E402

FIELDS = ("u", "v", "a", "b", "angle", "diam", "conf", "ncc", "agree", "amp", "vote", "src",
          "balance", "contrast")


def corrected(iid: str, out: Path) -> Path:
    """Stage ``correct`` of a sample frame; its output folder."""
    from pipeline.cli.main import main as cli_main

    cli_main(["run", str(REPO / "sample_images" / f"{iid}.png"), "--out", str(out), "--to",
              "correct", "--no-report", "--quiet"])
    return _latest(out / iid / "01_correct")


def probe(iid: str, tmp: Path, *, min_diameter_px: float) -> list[dict]:
    """Rim evidence at the true centre and radius of each large catalogue crater."""
    src = corrected(iid, tmp)
    img, _ = read_image(src / "corrected.tif")
    mask, _ = read_image(src / "mask.tif")
    meta = json.loads((src / "mapping.json").read_text())
    seen = {}

    def spy(std, valid, cands, az, levels, **kw):  # the detector's own pyramid and options
        seen.update(std=std, valid=valid, az=az, levels=levels, kw=kw)
        return fit(std, valid, cands, az, levels, **kw)

    fit = cd._fit_rims
    cd._fit_rims = spy
    try:
        cd.detect_craters(img, sun_azimuth_deg=meta["sun_azimuth_deg"],
                          sun_elevation_deg=meta["sun_elevation_deg"], mask=mask > 0,
                          options=cd.DetectOptions(min_confidence=0.0))
    finally:
        cd._fit_rims = fit
    uv, d, _ = real_truth(iid, "wac_reference")
    sel = d >= min_diameter_px
    n = int(sel.sum())
    # (u, v, r, ncc, amplitude, vote, from_votes): the evidence columns are placeholders
    seeds = np.c_[uv[sel], d[sel] / 2, np.full((n, 3), 0.5), np.zeros(n)]
    rows = []
    for f in fit(seen["std"], seen["valid"], seeds, seen["az"], seen["levels"], **seen["kw"]):
        r = dict(zip(FIELDS, f, strict=True))
        j = int(np.argmin(np.hypot(uv[sel, 0] - r["u"], uv[sel, 1] - r["v"])))
        rows.append({"image_id": iid, "truth_uv_px": np.round(uv[sel][j], 1).tolist(),
                     "truth_diameter_px": round(float(d[sel][j]), 1),
                     "fit_diameter_px": round(float(r["diam"]), 1),
                     "fit_offset_px": round(float(np.hypot(*(uv[sel][j] - [r["u"], r["v"]]))),
                                            1),
                     "agreement": round(float(r["agree"]), 2),
                     "balance": round(float(r["balance"]), 2),
                     "contrast": round(float(r["contrast"]), 2)})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rim-level-rmax", type=float, default=cd._RIM_LEVEL_RMAX,
                    help="the rim fit's pyramid level keeps the radius below this (px)")
    ap.add_argument("--min-diameter-px", type=float, default=80.0)
    a = ap.parse_args(argv)
    old = cd._RIM_LEVEL_RMAX
    cd._RIM_LEVEL_RMAX = a.rim_level_rmax
    try:
        with tempfile.TemporaryDirectory(prefix="rim_probe_") as tmp:
            for iid in ("AS15-M-0297", "AS15-M-0298"):
                for r in probe(iid, Path(tmp), min_diameter_px=a.min_diameter_px):
                    print(json.dumps(r))
    finally:
        cd._RIM_LEVEL_RMAX = old
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
