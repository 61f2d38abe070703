"""How much better could a classifier on the same evidence sort detect's rim fits?

Runs ``correct`` + ``detect`` at ``min_confidence`` 0 on the detection benchmark's simulated
and low-Sun frames of the given seeds (``bench/bench_detect.py``'s suites and cache), labels
every rim fit of at least 10 px (1: a visible catalogue crater, 2: a hidden one, 0: neither;
``pipeline.detect_eval.detection_labels``), then compares on the test seed, by the recall of
catalogue craters at precision 0.90 and 0.85:

* the shipped ``CONFIDENCE_WEIGHTS``;
* the same logistic model refitted on the training seeds (``detect_eval.fit_logistic``);
* scikit-learn's ``HistGradientBoostingClassifier`` on the same 8 features (an upper bound of
  what they carry; needs scikit-learn, which is **not** a dependency of the project: install
  it in another environment and point ``--sklearn-path`` at its site-packages).

    python scripts/confidence_ceiling.py --train 7 11 --test 5 [--sklearn-path DIR]

docs/detect.md quotes its result (test seed 5, at precision 0.90: 0.646 / 0.638 / 0.659).
Takes about 8 min per seed on 2 cores (renders are cached under bench/results/tmp/detect).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))


def collect(seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Features (N, 12), labels (N,) and the number of truth craters of one seed's frames."""
    import bench_detect as bd
    import cv2

    bd.FIT[0] = True
    bd.OVERRIDES[:] = ["detect.min_confidence=0.0"]
    cv2.setNumThreads(1)
    cache = REPO / "bench" / "results" / "tmp" / "detect"
    X, lab, n_true = [], [], 0
    for plan, suites_file in ((bd.FULL, None), (bd.FULL_LOWSUN, bd.LOWSUN_FILE)):
        for suite, n in plan.items():
            folder = cache / f"{suite}-{seed}-f"
            for row in bd.current_suite(suite, n=n, seed=seed, folder=folder,
                                        suites_path=suites_file):
                r = bd.run_simulated(folder, row, suite, cache / "ceiling")
                X.append(r["_fit"][0])
                lab.append(r["_fit"][1])
                n_true += r["ours"]["n_true"]
    return np.concatenate(X), np.concatenate(lab), n_true


def recall_at_precision(p, lab, n_true, precision: float) -> float:
    """Largest recall of truth craters among thresholds whose precision is at least this."""
    o = np.argsort(-p)
    good = np.cumsum(lab[o] > 0) / np.arange(1, len(o) + 1)
    rec = np.cumsum(lab[o] == 1) / max(n_true, 1)
    ok = good >= precision
    return float(rec[ok].max()) if ok.any() else 0.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", type=int, nargs="+", default=[7, 11])
    ap.add_argument("--test", type=int, default=5)
    ap.add_argument("--sklearn-path", default="",
                    help="site-packages of an environment with scikit-learn (appended last)")
    args = ap.parse_args(argv)
    from pipeline.crater_detection import CONFIDENCE_WEIGHTS
    from pipeline.detect_eval import fit_logistic

    parts = [collect(s) for s in args.train]
    Xt = np.concatenate([p[0] for p in parts])
    yt = (np.concatenate([p[1] for p in parts]) > 0).astype(float)
    Xe, le, ne = collect(args.test)

    def sig(z):
        return 1.0 / (1.0 + np.exp(-z))

    models = {"shipped weights": sig(Xe @ np.asarray(CONFIDENCE_WEIGHTS)),
              "logistic refit": sig(Xe @ fit_logistic(Xt, yt))}
    if args.sklearn_path:
        sys.path.append(args.sklearn_path)
    try:
        from sklearn.ensemble import HistGradientBoostingClassifier
    except ImportError:
        print("scikit-learn not importable: gradient boosting skipped (see --sklearn-path)")
    else:  # the 8 features without the intercept and the interaction columns
        hgb = HistGradientBoostingClassifier(max_iter=300, learning_rate=0.05, random_state=0)
        models["gradient boosting"] = hgb.fit(Xt[:, 1:9], yt).predict_proba(Xe[:, 1:9])[:, 1]
    print(f"train seeds {args.train}: {len(yt)} fits; test seed {args.test}: {len(le)} fits, "
          f"{ne} truth craters")
    for name, p in models.items():
        print(f"  {name:18s} recall at precision 0.90: "
              f"{recall_at_precision(p, le, ne, 0.90):.3f}, at 0.85: "
              f"{recall_at_precision(p, le, ne, 0.85):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
