"""How much better could a classifier on the same evidence sort detect's rim fits?

Runs ``correct`` + ``detect`` at ``min_confidence`` 0 on the detection benchmark's simulated
and low-Sun frames of the given seeds (``bench/bench_detect.py``'s suites and cache), labels
every rim fit of at least 10 px (1: a visible catalogue crater, 2: a hidden one, 0: neither;
``pipeline.evaluate.detect_eval.detection_labels``), then compares on the test seed, by the
recall of catalogue craters at precision 0.90 and 0.85:

* the shipped ``CONFIDENCE_WEIGHTS``;
* the same logistic model refitted on the training seeds (``detect_eval.fit_logistic``);
* OpenCV's random forest (``cv2.ml.RTrees``, 150 trees) on the same 8 features, and on
  those plus 72 appearance features: the standardised image sampled on a polar grid around
  each fit (10 radii from 0 to 2 rim radii, 12 azimuths from the Sun's, on the pyramid level
  that keeps the radius at 6-12 px), each fit's samples standardised and folded about the
  Sun's axis, plus the folding's asymmetry and the samples' spread (``polar_features``);
* scikit-learn's ``HistGradientBoostingClassifier`` on the 8 features (an upper bound of
  what they carry; needs scikit-learn, which is **not** a dependency of the project: install
  it in another environment and point ``--sklearn-path`` at its site-packages).

    python scripts/confidence_ceiling.py --train 7 11 --test 5 [--sklearn-path DIR]

docs/detect.md quotes its result (test seed 5, at precision 0.90: 0.646 / 0.638 / 0.659;
forest 0.645, with the appearance features 0.641, the appearance features alone 0.580).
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


RHO = np.array([0.0, 0.25, 0.5, 0.7, 0.85, 1.0, 1.15, 1.3, 1.6, 2.0])  # x the rim radius
N_AZ = 12


def polar_features(std: np.ndarray, uv: np.ndarray, radius_px: np.ndarray,
                   sun_azimuth_deg: float) -> np.ndarray:
    """Appearance of each fit in the Sun's frame, shape (N, 72).

    ``std``: the standardised image (H, W); ``uv`` (N, 2) px and ``radius_px`` (N,): the fits.
    The image is sampled at ``RHO x radius`` on ``N_AZ`` azimuths starting at the Sun's, on
    the pyramid level that keeps the radius at 6-12 px; each fit's samples are standardised,
    averaged with their mirror image about the Sun's axis (7 azimuths of 0-180 deg kept),
    followed by the mean absolute asymmetry and the samples' spread before standardising.
    """
    import cv2

    u, v, r = uv[:, 0], uv[:, 1], np.asarray(radius_px, float)
    lev = np.clip(np.floor(np.log2(np.maximum(r, 1.0) / 6.0)), 0, 6).astype(int)
    pyr = [np.asarray(std, np.float32)]
    for _ in range(6):
        pyr.append(cv2.pyrDown(pyr[-1]) if min(pyr[-1].shape) > 8 else pyr[-1])
    th = np.radians(sun_azimuth_deg) + np.arange(N_AZ) * 2 * np.pi / N_AZ
    out = np.zeros((len(u), len(RHO) * N_AZ), np.float32)
    for L in np.unique(lev):
        s, sc = np.flatnonzero(lev == L), 2.0**L
        rr = r[s, None, None] * RHO[None, :, None] / sc
        x = (u[s, None, None] / sc - 0.5) + rr * np.cos(th)[None, None, :]
        y = (v[s, None, None] / sc - 0.5) + rr * np.sin(th)[None, None, :]
        out[s] = cv2.remap(pyr[L], x.reshape(len(s), -1).astype(np.float32),
                           y.reshape(len(s), -1).astype(np.float32), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT)
    spread = out.std(axis=1)
    z = (out - out.mean(axis=1, keepdims=True)) / np.maximum(spread, 1e-3)[:, None]
    p = z.reshape(len(u), len(RHO), N_AZ)
    mirror = p[:, :, (-np.arange(N_AZ)) % N_AZ]
    sym = 0.5 * (p + mirror)[:, :, :N_AZ // 2 + 1].reshape(len(u), -1)
    return np.c_[sym, 0.5 * np.abs(p - mirror).mean(axis=(1, 2)), spread]


def _run_polar(run: Path) -> np.ndarray:
    """:func:`polar_features` of the fits of at least 10 px of one cached run."""
    import csv
    import json

    from pipeline.detect.crater_detection import standardise
    from pipeline.io.imageio import read_image

    rows = list(csv.DictReader(open(run / "02_detect" / "latest" / "craters.csv")))
    if not rows:
        return np.zeros((0, len(RHO) * (N_AZ // 2 + 1) + 2), np.float32)
    uv = np.array([[float(r["u_px"]), float(r["v_px"])] for r in rows])
    d = np.array([float(r["diameter_px"]) for r in rows])
    cor = run / "01_correct" / "latest"
    std, _, _ = standardise(read_image(cor / "corrected.tif")[0],
                            read_image(cor / "mask.tif")[0] > 0)
    sun = json.loads((cor / "mapping.json").read_text())["sun_azimuth_deg"]
    k = d >= 10
    return polar_features(std, uv[k], d[k] / 2, sun)


def collect(seed: int) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """Features (N, 12), labels (N,), the number of truth craters and the appearance
    features (N, 72) of one seed's frames."""
    import bench_detect as bd
    import cv2

    bd.FIT[0] = True
    bd.OVERRIDES[:] = ["detect.min_confidence=0.0"]
    cv2.setNumThreads(1)
    cache = REPO / "bench" / "results" / "tmp" / "detect"
    X, lab, n_true, P = [], [], 0, []
    for plan, suites_file in ((bd.FULL, None), (bd.FULL_LOWSUN, bd.LOWSUN_FILE)):
        for suite, n in plan.items():
            folder = cache / f"{suite}-{seed}-f"
            for row in bd.current_suite(suite, n=n, seed=seed, folder=folder,
                                        suites_path=suites_file):
                r = bd.run_simulated(folder, row, suite, cache / "ceiling")
                X.append(r["_fit"][0])
                lab.append(r["_fit"][1])
                P.append(_run_polar(cache / "ceiling" / "runs" / row["image_id"]))
                n_true += r["ours"]["n_true"]
    return np.concatenate(X), np.concatenate(lab), n_true, np.concatenate(P)


def recall_at_precision(p, lab, n_true, precision: float) -> float:
    """Largest recall of truth craters among thresholds whose precision is at least this."""
    o = np.argsort(-p)
    good = np.cumsum(lab[o] > 0) / np.arange(1, len(o) + 1)
    rec = np.cumsum(lab[o] == 1) / max(n_true, 1)
    ok = good >= precision
    return float(rec[ok].max()) if ok.any() else 0.0


def forest(Xt, yt, Xe, *, n_trees: int = 150) -> np.ndarray:
    """Share of the trees of an OpenCV random forest (trained on ``Xt``, ``yt``) that vote
    for a crater, for each row of ``Xe``."""
    import cv2

    rt = cv2.ml.RTrees_create()
    rt.setMaxDepth(16)
    rt.setMinSampleCount(10)
    rt.setTermCriteria((cv2.TERM_CRITERIA_MAX_ITER, n_trees, 0))
    cv2.setRNGSeed(0)
    rt.train(np.asarray(Xt, np.float32), cv2.ml.ROW_SAMPLE, (np.asarray(yt) > 0).astype(np.int32))
    votes = rt.getVotes(np.asarray(Xe, np.float32), 0)[1:].astype(float)
    return votes[:, 1] / np.maximum(votes.sum(axis=1), 1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", type=int, nargs="+", default=[7, 11])
    ap.add_argument("--test", type=int, default=5)
    ap.add_argument("--sklearn-path", default="",
                    help="site-packages of an environment with scikit-learn (appended last)")
    args = ap.parse_args(argv)
    from pipeline.detect.crater_detection import CONFIDENCE_WEIGHTS
    from pipeline.evaluate.detect_eval import fit_logistic

    parts = [collect(s) for s in args.train]
    Xt = np.concatenate([p[0] for p in parts])
    yt = (np.concatenate([p[1] for p in parts]) > 0).astype(float)
    Pt = np.concatenate([p[3] for p in parts])
    Xe, le, ne, Pe = collect(args.test)

    def sig(z):
        return 1.0 / (1.0 + np.exp(-z))

    models = {"shipped weights": sig(Xe @ np.asarray(CONFIDENCE_WEIGHTS)),
              "logistic refit": sig(Xe @ fit_logistic(Xt, yt))}
    models.update({
        "forest": forest(Xt[:, 1:9], yt, Xe[:, 1:9]),
        "forest + appearance": forest(np.c_[Xt[:, 1:9], Pt], yt, np.c_[Xe[:, 1:9], Pe]),
        "forest, appearance": forest(Pt, yt, Pe)})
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
