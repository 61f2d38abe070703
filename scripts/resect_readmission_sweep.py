"""Resect alone on the rendered `trn` / `trn_dense` runs with and without the re-admission,
and the fix's normalised residuals against the distance from the image centre.

Needs the renders and identify runs that ``bench/bench_fix.py --sim-cache DIR`` keeps (the
default DIR is bench/results/tmp/fix_sim). Simulator layer, position-sigma cap lifted; errors
against the simulator's truth. Prints the table of docs/resect.md ("Re-admission") and the
residual profile; about 1 min per setting on 2 cores.

    python scripts/resect_readmission_sweep.py [--sim-cache DIR] [--alpha 0 1e-2 1e-3]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import bench_fix as bf  # noqa: E402

SUITES = (("trn", 100), ("trn_dense", 60))
RADIUS_BINS_PX = (0, 150, 300, 450, 600, 800)


def sweep(cache: Path, alphas, out: Path) -> None:
    img = cache / "img"
    for suite, n in SUITES:
        for alpha in alphas:
            err, m2, n_in, wrong, rad, nrm = [], [], [], 0, [], []
            for png in sorted(img.glob(f"{suite}-0-*.png"))[:n]:
                iid = png.stem
                idf = bf._latest_file(cache / "out" / iid, "03_identify", "identify.json")
                if not idf or json.loads(idf.read_text()).get("status") != "ok":
                    continue
                truth = json.loads((img / f"{iid}.truth.json").read_text())
                od = out / f"{alpha:g}" / iid
                fix = bf.resect_direct(cache / "out" / iid, png, img / f"{iid}.json", od,
                                       **{**bf.SIMULATOR_MODEL, "max_position_sigma_gsd": 1000.0,
                                          "readmit_alpha": float(alpha)})
                if fix["status"] != "fixed":
                    continue
                sc = bf._score_fix(fix, np.array(truth["cam_from_world_rotation"]),
                                   np.array(truth["position_km"]), truth["gsd_km"]["centre"])
                err.append(sc["err_gsd"])
                m2.append(sc["mahalanobis"] ** 2)
                n_in.append(fix["n_inliers"])
                wrong += sc["wrong"]
                cam = truth["camera"]
                with open(od / "residuals.csv", newline="") as fh:
                    for r in csv.DictReader(fh):
                        rad.append(np.hypot(float(r["u_px"]) - cam["cx"],
                                            float(r["v_px"]) - cam["cy"]))
                        nrm.append(float(r["normalised"]))
            print(f"{suite} readmit_alpha {alpha:g}: {len(err)} resected, mean inliers "
                  f"{np.mean(n_in):.1f}, error mean {np.mean(err):.2f} / median "
                  f"{np.median(err):.2f} GSD, NEES {np.mean(m2):.2f}, wrong {wrong}", flush=True)
            rad, nrm = np.array(rad), np.array(nrm)
            for a, b in zip(RADIUS_BINS_PX[:-1], RADIUS_BINS_PX[1:], strict=True):
                m = (rad >= a) & (rad < b)
                if m.any():
                    print(f"    {a}-{b} px from the centre: {m.sum()} inliers, normalised RMS "
                          f"{np.sqrt(np.mean(nrm[m] ** 2) / 2):.3f}, beyond 3 sigma "
                          f"{np.mean(nrm[m] > 3):.3f} (chi2 expects 0.011)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-cache", default=str(REPO / "bench" / "results" / "tmp" / "fix_sim"))
    ap.add_argument("--alpha", type=float, nargs="+", default=[0.0, 1e-2, 1e-3])
    args = ap.parse_args(argv)
    cache = Path(args.sim_cache)
    if not (cache / "img").is_dir():
        print(f"{cache}: no renders; run bench/bench_fix.py --sim-cache {cache} first",
              file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="readmit_") as tmp:
        sweep(cache, args.alpha, Path(tmp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
