"""Where the time of the README's main job goes: ``selenofix run`` on the bundled sample.

Each round, in fresh processes (as a user runs it):

1. ``selenofix --help``: the command line's start-up alone (imports, parser);
2. ``selenofix run sample_images/AS15-M-0297.png`` into an empty output folder: the whole job,
   with each stage's own time from its manifest (``elapsed_s``);
3. the same command again, unchanged: every stage is reused from the store, so its wall time
   is the fixed part (start-up, the store's checks, the HTML report).

Medians over the rounds, and the ratios of the fixed part and of the stages to the whole job
(the baseline of the same run, since the machines are shared). The report's own time is the
rerun's wall time less the start-up's.

Usage: ``python bench/bench_sample_run.py --out bench/results/sample_run.json [--quick]
[--rounds N] [--image PATH]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("correct", "detect", "identify", "resect", "heights")


def _wall(cmd: list[str]) -> float:
    """Wall time of one command in a fresh process, s (fails loudly on a non-zero exit)."""
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def stage_times(image_dir: Path) -> dict[str, float]:
    """Each stage's ``elapsed_s`` from the manifest of its latest result, s."""
    out = {}
    for k, name in enumerate(STAGES, start=1):
        m = image_dir / f"{k:02d}_{name}" / "latest" / "manifest.json"
        out[name] = float(json.loads(m.read_text())["elapsed_s"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "sample_run.json"))
    ap.add_argument("--quick", action="store_true", help="one round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--image", default="sample_images/AS15-M-0297.png")
    args = ap.parse_args(argv)
    rounds = 1 if args.quick else args.rounds
    cli = [sys.executable, "-m", "pipeline.cli.main"]
    image = Path(args.image)
    rows = []
    for r in range(rounds):
        tmp = Path(tempfile.mkdtemp(prefix="bench_sample_run_"))
        try:
            run = [*cli, "run", str(image), "--out", str(tmp), "--quiet"]
            row = {"startup_s": _wall([*cli, "--help"]), "run_s": _wall(run)}
            fix = json.loads((tmp / image.stem / "fix.json").read_text())
            row.update(status=fix["status"], n_inliers=fix.get("n_inliers"),
                       stages_s=stage_times(tmp / image.stem), rerun_s=_wall(run))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        rows.append(row)
        print(f"round {r + 1}: run {row['run_s']:.2f} s, rerun {row['rerun_s']:.2f} s, "
              f"start-up {row['startup_s']:.2f} s, stages "
              + " ".join(f"{k} {v:.2f}" for k, v in row["stages_s"].items()), flush=True)

    def med(f):
        return float(np.median([f(x) for x in rows]))

    stages = {k: med(lambda x, k=k: x["stages_s"][k]) for k in STAGES}
    run_s, rerun_s, start_s = med(lambda x: x["run_s"]), med(lambda x: x["rerun_s"]), \
        med(lambda x: x["startup_s"])
    summary = {
        "image": str(image), "rounds": rounds, "statuses": sorted({x["status"] for x in rows}),
        "run_s": run_s, "rerun_s": rerun_s, "startup_s": start_s,
        "report_and_checks_s": med(lambda x: x["rerun_s"] - x["startup_s"]),
        "stages_s": stages, "stages_total_s": med(lambda x: sum(x["stages_s"].values())),
        "ratio_rerun_over_run": med(lambda x: x["rerun_s"] / x["run_s"]),
        "ratio_stages_over_run": med(lambda x: sum(x["stages_s"].values()) / x["run_s"]),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    print(json.dumps(summary, indent=1))
    return 0 if summary["statuses"] == ["fixed"] else 1


if __name__ == "__main__":
    sys.exit(main())
