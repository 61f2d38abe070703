"""Batch benchmark and acceptance run (issue 8).

A simulated archive (suite ``archive`` of configs/suites.yaml, 512 x 512 px) with 5 % of its
files deliberately broken goes through ``selenofix batch``:

1. with 1 worker, then with 2 workers, each into a fresh output folder: images per minute,
   the scaling ratio, the peak memory of a worker, and the per-stage time breakdown (from the
   stage manifests);
2. a third run with 2 workers is killed (SIGKILL) when half of the images are done, then rerun:
   its index must equal the uninterrupted run's (status, reason, stage keys per image).

Usage: ``python bench/bench_batch.py --out bench/results/batch.json [--quick] [--n N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.run.batch import run_batch
from pipeline.run.batch_index import read_index

ROOT = Path(__file__).resolve().parents[1]
STABLE = ("image_id", "status", "reason", "stages")


def render_archive(n: int, seed: int) -> Path:
    """Render (or reuse) the archive suite into bench/results/tmp/."""
    folder = ROOT / "bench" / "results" / "tmp" / f"archive-{seed}-{n}"
    from pipeline.simulate.simulate import suite_is_current

    if not suite_is_current(folder / "index.json", n=n):
        subprocess.run([sys.executable, "-m", "pipeline.cli.main", "simulate", "suite", "archive",
                        "--n", str(n), "--seed", str(seed), "--out", str(folder)], check=True,
                       stdout=subprocess.DEVNULL)
    return folder


def break_some(src: Path, dst: Path, fraction: float) -> list[str]:
    """Copy the archive and break every k-th image in one of three ways; return their ids."""
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    images = sorted(dst.glob("*.png"))
    step = max(1, round(1 / fraction))
    broken = []
    for k, img in enumerate(images[::step]):
        how = k % 3
        if how == 0:
            img.write_bytes(img.read_bytes()[:1000])  # truncated image
        elif how == 1:
            side = img.with_suffix(".json")
            doc = json.loads(side.read_text())
            del doc["prior"]["position_km"]  # sidecar missing a key
            side.write_text(json.dumps(doc))
        else:
            side = img.with_suffix(".json")
            side.write_text(side.read_text().replace('"position_sigma_km": ',
                                                     '"position_sigma_km": NaN, "x": ', 1))
        broken.append(img.stem)
    return broken


def stage_breakdown(out: Path) -> dict[str, dict[str, float]]:
    """Median and total seconds per stage over the images of a run (from the manifests)."""
    times: dict[str, list[float]] = {}
    for manifest in out.glob("*/*_*/v*-*/manifest.json"):
        m = json.loads(manifest.read_text())
        times.setdefault(m["stage"], []).append(m["elapsed_s"])
    return {k: {"median_s": float(np.median(v)), "total_s": float(np.sum(v)), "n": len(v)}
            for k, v in sorted(times.items())}


_TIMED = """
import json, resource, sys, time
from pathlib import Path
from pipeline.run.batch import run_batch
images = [Path(p) for p in json.loads(sys.argv[1])]
t0 = time.perf_counter()
s = run_batch(images, out=sys.argv[2], jobs=int(sys.argv[3]), show_progress=False,
              reports=False)
print(json.dumps({"elapsed_s": time.perf_counter() - t0, "counts": s.counts,
                  "exit_status": s.exit_status,
                  "peak_worker_rss_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
                  / 1024}))
"""


def timed_batch(images, out: Path, jobs: int) -> dict:
    """A batch in a fresh process (so that its workers' peak memory is theirs alone)."""
    if out.exists():
        shutil.rmtree(out)
    done = subprocess.run([sys.executable, "-c", _TIMED, json.dumps([str(p) for p in images]),
                           str(out), str(jobs)], check=True, capture_output=True, text=True)
    r = json.loads(done.stdout.strip().splitlines()[-1])
    r.update(jobs=jobs, images_per_min=60 * len(images) / r["elapsed_s"],
             stages=stage_breakdown(out))
    return r


def killed_and_resumed(images, out: Path, ref_rows, jobs: int) -> dict:
    if out.exists():
        shutil.rmtree(out)
    code = ("import sys, json; from pathlib import Path; from pipeline.run.batch import run_batch; "
            "run_batch([Path(p) for p in json.loads(sys.argv[1])], out=sys.argv[2], "
            f"jobs={jobs}, show_progress=False, reports=False)")
    proc = subprocess.Popen([sys.executable, "-c", code, json.dumps([str(p) for p in images]),
                             str(out)], start_new_session=True)
    half = len(images) // 2
    while proc.poll() is None:
        if (out / "index.sqlite").is_file() and len(read_index(out / "index.sqlite")) >= half:
            break
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_at_kill = len(read_index(out / "index.sqlite"))
    summary = run_batch(images, out=out, jobs=jobs, show_progress=False, reports=False)
    rows = read_index(out / "index.sqlite")
    same = [{k: r[k] for k in STABLE} for r in rows] == [{k: r[k] for k in STABLE}
                                                        for r in ref_rows]
    dirs = [len([d for d in s.iterdir() if d.name.startswith("v")])
            for s in out.glob("*/*_*") if s.is_dir()]
    return {"done_at_kill": done_at_kill, "skipped_on_rerun": summary.skipped,
            "index_equal_to_uninterrupted": same,
            "max_versions_per_stage_dir": max(dirs) if dirs else 0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench/results/batch.json")
    ap.add_argument("--quick", action="store_true", help="20 images instead of 200")
    ap.add_argument("--n", type=int, default=None)
    ap.add_argument("--seed", type=int, default=8)
    args = ap.parse_args()
    n = args.n or (20 if args.quick else 200)
    work = ROOT / "bench" / "results" / "tmp" / "batch"
    src = render_archive(n, args.seed)
    broken = break_some(src, work / "inputs", 0.05)
    images = sorted((work / "inputs").glob("*.png"))
    one = timed_batch(images, work / "out1", 1)
    mem_after_one = one["peak_worker_rss_mib"]
    two = timed_batch(images, work / "out2", 2)
    ref_rows = read_index(work / "out2" / "index.sqlite")
    rows = {r["image_id"]: r for r in ref_rows}
    bad = {i: rows[i]["reason"] for i in broken if i in rows}
    good_ok = all(r["status"] in ("fixed", "no_fix") for i, r in rows.items()
                  if i not in broken)
    kill = killed_and_resumed(images, work / "out3", ref_rows, 2)
    result = {
        "n_images": len(images), "n_broken": len(broken), "suite": "archive",
        "seed": args.seed, "one_worker": one, "two_workers": two,
        "scaling_ratio": two["images_per_min"] / one["images_per_min"],
        "peak_worker_rss_mib": mem_after_one,
        "broken_recorded": {"all_bad_input": all(rows[i]["status"] == "bad_input"
                                                 for i in broken),
                            "examples": dict(list(bad.items())[:3])},
        "good_images_fixed_or_no_fix": good_ok,
        "exit_status_expected_2": two["exit_status"] == 2,
        "kill_and_resume": kill,
        "cpu_count": os.cpu_count(),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{len(images)} images ({len(broken)} broken): 1 worker {one['images_per_min']:.1f}/min,"
          f" 2 workers {two['images_per_min']:.1f}/min, ratio {result['scaling_ratio']:.2f}; "
          f"peak worker RSS {mem_after_one:.0f} MiB; counts {two['counts']}; "
          f"kill+resume index equal: {kill['index_equal_to_uninterrupted']}")


if __name__ == "__main__":
    main()
