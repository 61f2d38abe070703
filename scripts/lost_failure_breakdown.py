"""Why rendered frames fail lost-in-space identification: how many catalogue craters they show.

For each row of the rendered lost-in-space suite in ``bench/results/fix.json``
(``simulated_trn_lost``, simulator layer) it counts, from the simulator's truth and the
detections of the same render in the benchmark's cache (the tracking run's ``detect``
output, ``--sim-cache``; the lost run takes the Sun's azimuth from the image and detects
almost the same craters):

* the visible catalogue craters;
* the detections matched one-to-one to them (``match_craters``: centre within 0.5 D,
  diameters within 1.5 x);
* how many of the 10, 20, 50 and 100 largest detections are catalogue craters (the lost query
  forms its triads among the ``lost_n_det_max`` = 100 largest).

Writes ``bench/results/lost_failure_breakdown.json`` and prints a table (docs/identify.md).

    python scripts/lost_failure_breakdown.py [--cache bench/results/tmp/fix_sim] [--out FILE]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_fix import _latest_file  # noqa: E402

from pipeline.detect.crater_detection import match_craters  # noqa: E402

TOPS = (10, 20, 50, 100)


def frame_counts(cache: Path, iid: str) -> dict | None:
    """Catalogue craters visible, detected, and among the largest detections of one render."""
    truth = json.loads((cache / "img" / f"{iid}.truth.json").read_text())
    vis = [c for c in truth["craters"] if c["visible"]]
    t_uv = np.array([[c["u_px"], c["v_px"]] for c in vis]).reshape(-1, 2)
    t_d = np.array([c["diameter_px"] for c in vis])
    f = _latest_file(cache / "out" / iid, "02_detect", "craters.csv")
    if f is None:
        return None
    with open(f) as fh:
        rows = list(csv.DictReader(fh))
    uv = np.array([[float(r["u_px"]), float(r["v_px"])] for r in rows]).reshape(-1, 2)
    d = np.array([float(r["diameter_px"]) for r in rows])
    true = np.zeros(len(d), bool)
    if len(d) and len(t_d):
        p = match_craters(uv, d, t_uv, t_d)
        true[p[:, 0]] = True
    order = np.argsort(-d, kind="stable")
    return {"visible": len(vis), "detected": len(d), "catalogue_detected": int(true.sum()),
            "catalogue_in_largest": {str(k): int(true[order[:k]].sum()) for k in TOPS}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fix", type=Path, default=REPO / "bench/results/fix.json")
    ap.add_argument("--cache", type=Path, default=REPO / "bench/results/tmp/fix_sim")
    ap.add_argument("--out", type=Path, default=REPO / "bench/results/lost_failure_breakdown.json")
    a = ap.parse_args(argv)
    rows = json.loads(a.fix.read_text())["simulated_trn_lost"]["simulator"]["rows"]
    out = []
    print(f"{'image':12s} {'status':7s} {'visible':>7s} {'detected':>8s} {'cat.det':>7s}  "
          + " ".join(f"top{k:<3d}" for k in TOPS) + "  reason")
    for r in rows:
        c = frame_counts(a.cache, r["image_id"])
        if c is None:
            print(f"{r['image_id']}: no cached detections in {a.cache}", file=sys.stderr)
            continue
        row = {"image_id": r["image_id"], "status": r["status"],
               "identified": r.get("n_inliers") is not None, "reason": r.get("reason", ""), **c}
        out.append(row)
        tops = " ".join(f"{c['catalogue_in_largest'][str(k)]:<6d}" for k in TOPS)
        print(f"{r['image_id']:12s} {r['status']:7s} {c['visible']:7d} {c['detected']:8d} "
              f"{c['catalogue_detected']:7d}  {tops} {row['reason'][:60]}")
    a.out.write_text(json.dumps({"source": str(a.fix.relative_to(REPO)) if a.fix.is_relative_to(
        REPO) else str(a.fix), "rows": out}, indent=1) + "\n")
    ident = [r for r in out if r["identified"]]
    fail = [r for r in out if not r["identified"]]
    if ident and fail:
        print(f"identified: {len(ident)}, catalogue craters detected "
              f"{min(r['catalogue_detected'] for r in ident)}-"
              f"{max(r['catalogue_detected'] for r in ident)}; not identified: {len(fail)}, "
              f"{min(r['catalogue_detected'] for r in fail)}-"
              f"{max(r['catalogue_detected'] for r in fail)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
