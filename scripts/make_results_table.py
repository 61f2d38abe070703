"""Write docs/benchmarks.md: the measured numbers of the README's table, each read from
``bench/results/*.json`` by its key, with the seed registry's status of the data it was
measured on (``bench/seeds.yaml``).

    python scripts/make_results_table.py [--results bench/results] [--out docs/benchmarks.md]

A number in docs/benchmarks.md is always the one in bench/results (``tests/e2e/
test_bench_results.py`` checks each against its JSON); rerun this after ``make bench``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]

#: (part, quantity, results file, key path, format, scale, seeds entry); a key path is
#: dot-separated, ``[i]`` indexes a list; a list value is written ``a .. b``; ``scale`` 100
#: with a ``%`` format writes a fraction as a percentage
ROWS: list[tuple[str, str, str, str, str, float, str]] = [
    ("store and runner", "sample run, whole", "sample_run", "summary.run_s", "{:.1f} s", 1, ""),
    ("store and runner", "sample run, the stages", "sample_run", "summary.stages_total_s",
     "{:.1f} s", 1, ""),
    ("store and runner", "sample run, start-up", "sample_run", "summary.startup_s", "{:.1f} s",
     1, ""),
    ("store and runner", "unchanged rerun", "sample_run", "summary.rerun_s", "{:.1f} s", 1, ""),
    ("catalogue", "sphere selection 0.01 R, unified (median)", "catalogue",
     "results[0].tree_median_us", "{:.1f} us", 1, ""),
    ("catalogue", "cube selection 0.1 R, 2 M entries (median)", "catalogue",
     "results[12].tree_median_us", "{:.0f} us", 1, ""),
    ("detect", "recall, simulated", "detect", "summary.simulated.recall", "{:.2f}", 1,
     "detect"),
    ("detect", "precision, simulated", "detect", "summary.simulated.precision", "{:.2f}", 1,
     "detect"),
    ("detect", "precision 95 % interval", "detect", "summary.simulated.precision_ci95",
     "{:.2f}", 1, "detect"),
    ("detect", "recall, low Sun", "detect", "summary.lowsun.recall", "{:.2f}", 1, "detect"),
    ("detect", "median centre error, simulated", "detect",
     "summary.simulated.centre_err_px_median", "{:.2f} px", 1, "detect"),
    ("detect", "recall, 4 real frames against the WAC reference", "detect",
     "summary.real_wac.recall", "{:.2f}", 1, "detect"),
    ("detect", "time per Mpx, real frames", "detect", "summary.real.s_per_mpx", "{:.2f} s", 1,
     "detect"),
    ("identify + resect", "fixed, 200 views with >= 15 craters", "fix",
     "tracking_15plus.fix_rate", "{:.1f} %", 100, "fix.tracking_15plus"),
    ("identify + resect", "its 95 % interval", "fix", "tracking_15plus.fix_rate_ci95",
     "{:.1f} %", 100, "fix.tracking_15plus"),
    ("identify + resect", "wrong fixes", "fix", "tracking_15plus.wrong_fixes", "{:d}", 1,
     "fix.tracking_15plus"),
    ("identify + resect", "median error", "fix", "tracking_15plus.median_err_gsd",
     "{:.2f} GSD", 1, "fix.tracking_15plus"),
    ("identify + resect", "median error / CRLB", "fix", "tracking_15plus.median_err_over_crlb",
     "{:.2f}", 1, "fix.tracking_15plus"),
    ("identify + resect", "NEES (mean, 6 dof)", "fix", "tracking_15plus.mean_nees", "{:.1f}", 1,
     "fix.tracking_15plus"),
    ("identify + resect", "time, median", "fix", "tracking_15plus.median_time_s", "{:.3f} s", 1,
     "fix.tracking_15plus"),
    ("identify + resect", "time, p95", "fix", "tracking_15plus.p95_time_s", "{:.3f} s", 1,
     "fix.tracking_15plus"),
    ("identify + resect", "fixed, all 200 random views", "fix", "tracking.pycolmap.fix_rate",
     "{:.1f} %", 100, "fix.tracking"),
    ("identify + resect", "fixed, 1,000 held-out views", "fix",
     "tracking_15plus_heldout.fix_rate", "{:.1f} %", 100, "fix.tracking_15plus_heldout"),
    ("identify + resect", "held out: wrong-fix rate, upper 95 %", "fix",
     "tracking_15plus_heldout.wrong_fix_rate_upper95", "{:.1f} %", 100,
     "fix.tracking_15plus_heldout"),
    ("identify + resect", "held out: median error", "fix",
     "tracking_15plus_heldout.median_err_gsd", "{:.2f} GSD", 1, "fix.tracking_15plus_heldout"),
    ("identify + resect", "held out: NEES", "fix", "tracking_15plus_heldout.mean_nees", "{:.1f}",
     1, "fix.tracking_15plus_heldout"),
    ("identify + resect", "0.5 px noise: fixed", "fix",
     "tracking_15plus_noise.0.5px.fix_rate", "{:.1f} %", 100, "fix.tracking_15plus"),
    ("identify + resect", "2 px noise: fixed", "fix", "tracking_15plus_noise.2px.fix_rate",
     "{:.1f} %", 100, "fix.tracking_15plus"),
    ("identify + resect", "lost in space, >= 15 craters: fixed", "fix", "lost_15plus.fix_rate",
     "{:.1f} %", 100, "fix.lost"),
    ("identify + resect", "rendered trn_dense: fixed of 60", "fix",
     "simulated_trn_dense.simulator.fixed", "{:d}", 1, "fix.simulated"),
    ("identify + resect", "rendered trn: fixed of 100", "fix", "simulated_trn.simulator.fixed",
     "{:d}", 1, "fix.simulated"),
    ("identify + resect", "rendered highlands + maria: fixed of 32", "fix",
     "simulated.simulator.fixed", "{:d}", 1, "fix.simulated"),
    ("catalogue science", "2^20 subsets enumerated", "enumeration", "cases.degree3.tree_s",
     "{:.2f} s", 1, ""),
    ("simulator", "1024 x 1024 frame, nadir", "render",
     "scenes.nadir_low_sun.render_wall_s", "{:.1f} s", 1, ""),
    ("simulator", "rim locus - truth centre (median)", "render",
     "scenes.nadir_low_sun.rim_locus_minus_truth_px.centre.median", "{:.3f} px", 1, ""),
    ("batch", "images per minute, 1 worker", "batch", "one_worker.images_per_min", "{:.0f}", 1,
     ""),
    ("batch", "images per minute, 2 workers", "batch", "two_workers.images_per_min", "{:.0f}",
     1, ""),
    ("batch", "peak memory per worker", "batch", "peak_worker_rss_mib", "{:.0f} MiB", 1, ""),
]


def lookup(doc, key: str):
    """The value at a dot-separated key path with ``[i]`` list indices. A path part that is
    itself a key of the mapping (``0.5px``) is taken whole before splitting further."""
    node, rest = doc, key
    while rest:
        if isinstance(node, dict):
            for k in sorted(node, key=len, reverse=True):  # the longest key that matches
                if rest == k or rest.startswith(k + ".") or rest.startswith(k + "["):
                    node, rest = node[k], rest[len(k):].lstrip(".")
                    break
            else:
                raise KeyError(f"{key}: no key at {rest!r}")
        elif rest.startswith("["):
            i, _, rest = rest[1:].partition("]")
            node, rest = node[int(i)], rest.lstrip(".")
        else:
            raise KeyError(f"{key}: cannot index {type(node).__name__} with {rest!r}")
    return node


def _format(value, fmt: str, scale: float) -> str:
    if isinstance(value, list):
        return " .. ".join(_format(v, fmt, scale) for v in value)
    if "{:d}" in fmt:
        return fmt.format(int(value))
    return fmt.format(float(value) * scale)


def render(results: Path, seeds: dict) -> str:
    lines = [
        "# Benchmarks: the measured numbers",
        "",
        "Generated by `python scripts/make_results_table.py` from `bench/results/*.json` "
        "(`make bench` writes them); do not edit by hand. `tests/e2e/test_bench_results.py` "
        "checks every number against its JSON. The last column is the status of the data "
        "in `bench/seeds.yaml`: `tuning` (the method was chosen on it), `seen` (looked at "
        "before the method was frozen), `held_out` (drawn after it, never used to choose), "
        "or empty for timings and counts that no choice depends on.",
        "",
        "| part | quantity | value | source | data |",
        "|---|---|---|---|---|",
    ]
    cache: dict[str, dict] = {}
    for part, what, name, key, fmt, scale, seed_key in ROWS:
        if name not in cache:
            cache[name] = json.loads((results / f"{name}.json").read_text())
        value = _format(lookup(cache[name], key), fmt, scale)
        status = ""
        if seed_key:
            status = seeds_status(seeds, seed_key)
        lines.append(f"| {part} | {what} | {value} | `{name}.json`: `{key}` | {status} |")
    return "\n".join(lines) + "\n"


def seeds_status(seeds: dict, key: str) -> str:
    """``bench/seeds.yaml``'s status of a benchmark's data: ``"fix.tracking_15plus"`` is the
    entry ``tracking_15plus`` of benchmark ``fix``; ``"detect"`` the benchmark's ``used``."""
    bench, _, suite = key.partition(".")
    entry = seeds["benchmarks"][bench]
    if suite:
        entry = entry["suites"][suite]
    return str(entry["status"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results")
    ap.add_argument("--seeds", type=Path, default=REPO / "bench" / "seeds.yaml")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "benchmarks.md")
    args = ap.parse_args(argv)
    seeds = yaml.safe_load(args.seeds.read_text())
    args.out.write_text(render(args.results, seeds))
    print(f"wrote {args.out} ({len(ROWS)} numbers)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
