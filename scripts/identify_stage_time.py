"""What the identify stage's debug picture costs: its time with and without ``debug.png``.

On the first ``--n`` renders of each suite in the benchmark's cache (``bench_fix.py
--sim-cache``; their ``correct`` and ``detect`` outputs are reused), the identify stage runs
through the runner in one process, alternately with ``identify.debug_picture`` true and
false, into a scratch output folder; the time is the stage manifest's ``elapsed_s``. The
matches of the two runs are compared (the picture must not change them).

Writes ``bench/results/identify_stage_time.json`` and prints median and p95 per suite and
setting (docs/identify.md, "The identify stage's own time").

    python scripts/identify_stage_time.py [--cache bench/results/tmp/fix_sim] [--n 20]
        [--suites trn trn_dense] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=str(REPO / "bench" / "results" / "tmp" / "fix_sim"))
    ap.add_argument("--n", type=int, default=20, help="renders per suite")
    ap.add_argument("--suites", nargs="+", default=["trn", "trn_dense"])
    ap.add_argument("--seed", type=int, default=0, help="the renders' seed")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "identify_stage_time.json"))
    args = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from pipeline.cli.main import main as cli_main
    from pipeline.run.store import StageStore

    cache = Path(args.cache)
    res = {"n": args.n, "seed": args.seed, "suites": {}}
    with tempfile.TemporaryDirectory(prefix="identify_stage_time_") as tmp:
        out = Path(tmp)
        for suite in args.suites:
            pngs = sorted((cache / "img").glob(f"{suite}-{args.seed}-*.png"))[: args.n]
            if not pngs:
                print(f"{cache}: no {suite} renders (run bench_fix.py --sim-cache first)",
                      file=sys.stderr)
                return 2
            times = {"picture": [], "no_picture": []}
            same = []
            for png in pngs:
                iid = png.stem
                # the cached run's correct and detect outputs (links kept as links)
                shutil.copytree(cache / "out" / iid, out / iid, symlinks=True,
                                ignore=shutil.ignore_patterns("03_*", "04_*", "05_*"))
                matches = {}
                for key, flag in (("picture", "true"), ("no_picture", "false")):
                    cli_main(["run", str(png), "--out", str(out), "--from", "identify",
                              "--to", "identify", "--force", "--no-report", "--quiet",
                              "--set", f"identify.debug_picture={flag}"])
                    d = StageStore(out / iid, 3, "identify").latest()  # the run just made
                    times[key].append(json.loads((d / "manifest.json").read_text())["elapsed_s"])
                    matches[key] = (d / "matches.csv").read_text()
                same.append(matches["picture"] == matches["no_picture"])
            res["suites"][suite] = {
                **{f"{k}_{s}": float(f(t)) for k, t in times.items()
                   for s, f in (("median_s", np.median),
                                ("p95_s", lambda x: np.percentile(x, 95)))},
                "n_frames": len(pngs), "same_matches": bool(all(same)), "times_s": times}
    Path(args.out).write_text(json.dumps(res, indent=1))
    print("| suite | with debug.png: median (p95) | without | same matches |")
    print("|---|---|---|---|")
    for suite, r in res["suites"].items():
        print(f"| {suite} | {r['picture_median_s']:.3f} s ({r['picture_p95_s']:.3f}) | "
              f"{r['no_picture_median_s']:.3f} s ({r['no_picture_p95_s']:.3f}) | "
              f"{r['same_matches']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
