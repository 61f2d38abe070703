"""Figures of the detection and fix benchmarks, from their results files.

* ``docs/img/detect_recall.png`` (docs/detect.md): recall and precision per diameter bin of
  the simulated, low-Sun and real (WAC-reference truth) sets, and the recall of the
  simulated sets per depth/diameter bin (how degraded the crater is), from
  ``bench/results/detect.json``;
* ``docs/img/fix_sigma_vs_error.png`` (docs/identify.md): position error against the
  reported position sigma, both in GSD, of every resected rendered frame of ``trn`` and
  ``trn_dense`` with the ``position_sigma`` cap lifted, with the cap (2 GSD) and the two
  wrong-fix criteria (10 GSD, 5 sigma), from ``bench/results/fix.json``.

    python scripts/make_bench_figures.py     # after make bench (or its two benchmarks)
    python scripts/make_bench_figures.py --results DIR --out DIR   # e.g. a --quick run's
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
OUT = REPO / "docs" / "img"


def _bin_label(lo, hi, unit=""):
    return f">= {lo:g}{unit}" if hi is None else f"{lo:g}-{hi:g}{unit}"


def detect_figure(res: dict, path: Path) -> Path:
    """Recall/precision per diameter bin and recall per depth/diameter bin."""
    s = res["summary"]
    sets = [("simulated", "simulated"), ("lowsun", "low Sun"), ("real_wac", "real (WAC truth)")]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    bins = s["simulated"]["bins"]
    x = np.arange(len(bins))
    w = 0.27
    for k, (key, name) in enumerate(sets):
        rec = [b["recall"] if b["recall"] is not None else np.nan for b in s[key]["bins"]]
        pre = [b["precision"] if b["precision"] is not None else np.nan for b in s[key]["bins"]]
        bars = a1.bar(x + (k - 1) * w, rec, w, label=f"{name}: recall")
        if key != "real_wac":  # (against an incomplete catalogue: says little)
            a1.plot(x + (k - 1) * w, pre, "v", color=bars.patches[0].get_facecolor(),
                    markeredgecolor="k", label=f"{name}: precision")
        for xi, b in zip(x + (k - 1) * w, s[key]["bins"], strict=True):
            a1.text(xi, 0.02, str(b["n_true"]), ha="center", va="bottom", fontsize=7,
                    rotation=90)
    a1.axhline(0.9, color="0.4", ls="--", lw=0.8)
    lows = [b["d_min_px"] for b in bins]
    a1.set_xticks(x, [_bin_label(lo, hi, " px") for lo, hi in zip(lows, lows[1:] + [None],
                                                                   strict=True)])
    a1.set_ylim(0, 1.35)
    a1.set_xlabel("truth crater diameter (bars: number of truth craters)")
    a1.set_title("recall (bars), precision (triangles; simulated sets only), target 0.90",
                 fontsize=9)
    a1.legend(fontsize=7, loc="upper left", ncol=3)
    for key, name, m in (("simulated", "simulated", "o-"), ("lowsun", "low Sun", "s-")):
        dd = s[key].get("by_depth_ratio") or []
        if not dd:
            continue
        xs = np.arange(len(dd))
        a2.plot(xs, [np.nan if b["recall"] is None else b["recall"] for b in dd], m, label=name)
        for xi, b in zip(xs, dd, strict=True):
            if b["recall"] is None:  # no truth crater in the bin (a --quick run)
                continue
            a2.annotate(f"n={b['n_true']}", (xi, b["recall"]), textcoords="offset points",
                        xytext=(4, -12 if key == "lowsun" else 6), fontsize=7)
        a2.set_xticks(xs, [_bin_label(b["dd_min"], b["dd_max"]) for b in dd])
    if a2.get_legend_handles_labels()[0]:
        a2.legend(fontsize=8)
    a2.axhline(0.9, color="0.4", ls="--", lw=0.8)
    a2.set_ylim(0, 1.05)
    a2.set_xlabel("depth / diameter of the simulator's crater (fresh ~0.2)")
    a2.set_title("recall against degradation (>= 10 px)", fontsize=9)
    fig.suptitle(f"stage detect, held-out seed {res.get('seed')} "
                 f"(bench/results/detect.json)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fix_figure(res: dict, path: Path) -> Path:
    """Error against sigma of the uncapped resections of trn and trn_dense."""
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    ymax = 12.0
    for key, name, m in (("simulated_trn", "trn", "o"), ("simulated_trn_dense", "trn_dense", "s")):
        rows = [r for r in (res.get(key) or {}).get("simulator_uncapped", {}).get("rows", [])
                if r.get("status") == "fixed" and r.get("sigma_gsd")]
        if not rows:
            continue
        sg = np.array([r["sigma_gsd"] for r in rows])
        eg = np.array([r["err_gsd"] for r in rows])
        wrong = np.array([bool(r["wrong"]) for r in rows])
        ymax = max(ymax, 1.15 * float(eg.max()))
        ax.scatter(sg[~wrong], eg[~wrong], marker=m, s=18, alpha=0.7,
                   label=f"{name} ({len(rows)} resected)")
        if wrong.any():
            ax.scatter(sg[wrong], eg[wrong], marker="x", s=60, color="red", zorder=3,
                       label=f"{name}: wrong ({int(wrong.sum())})")
    lim = max(ax.get_xlim()[1], 2.5)
    xs = np.linspace(0, lim, 50)
    ax.plot(xs, 5 * xs, color="0.5", lw=0.8, ls=":", label="5 sigma (about: sigma = largest axis)")
    ax.axhline(10, color="red", lw=0.8, ls="--", label="10 GSD (wrong)")
    ax.axvline(2, color="k", lw=1.0, label="cap: fixed only left of 2 GSD")
    ax.set_xlim(0, lim)
    ax.set_ylim(0, ymax)
    ax.set_xlabel("reported position sigma (largest axis), GSD")
    ax.set_ylabel("position error against the truth, GSD")
    ax.set_title("rendered frames, simulator layer, cap lifted (bench/results/fix.json)",
                 fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=RESULTS, help="folder of the results files")
    ap.add_argument("--out", type=Path, default=OUT, help="folder of the figures")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    made = []
    det = args.results / "detect.json"
    if det.is_file():
        made.append(detect_figure(json.loads(det.read_text()), args.out / "detect_recall.png"))
    fix = args.results / "fix.json"
    if fix.is_file():
        made.append(fix_figure(json.loads(fix.read_text()), args.out / "fix_sigma_vs_error.png"))
    if not made:
        print(f"{args.results}: no detect.json or fix.json (run make bench first)",
              file=sys.stderr)
        return 2
    for p in made:
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
