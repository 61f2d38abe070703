"""Benchmark of stage ``detect`` (with ``correct`` before it) on simulated and real frames.

Simulated: images of the simulator's suites (``configs/suites.yaml``), truth = the visible
catalogue craters with their projected rims, plus the distractor craters (not catalogued,
projected with the true pose: a detection of one is not a false positive). Real: the Apollo
15 Metric frames AS15-M-0295..0298 of ``sample_images/`` (truth = catalogue craters inside the
footprint projected with the ISIS SPICE pose of 0297/0298 and its extrapolation along the
orbit for 0295/0296; that pose is itself off by about 10 px, so the centre error is also
given after a fitted 2-D similarity; set ``real_wac``: the same craters projected with the
WAC-registered reference pose of docs/real-frames.md).

Reported per set: recall, precision, F1 for craters >= 10 px, per diameter bin, median centre
error (px), median |diameter error| (%), detection time per megapixel on one core. Baseline
in the same run: scikit-image ``blob_log`` on the inverted corrected image (dark shadows as
blobs, no Sun model), ratios ours / baseline.

Usage::

    python bench/bench_detect.py --out bench/results/detect.json [--quick]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.evaluate.detect_eval import (  # noqa: E402
    pooled_rate_ci,
    project_craters,
    score,
    sun_frame_offsets,
)
from pipeline.geometry.camera import Pose, camera_from_sidecar  # noqa: E402

FULL = {"maria": 6, "highlands": 6, "oblique": 4}
QUICK = {"maria": 1, "highlands": 1}
#: suites of bench/detect_suites.yaml (a separate set: the Sun of the real Apollo frames)
LOWSUN_FILE = REPO / "bench" / "detect_suites.yaml"
FULL_LOWSUN = {"lowsun": 6}
QUICK_LOWSUN = {"lowsun": 1}
#: 0297/0298 with their cubes' SPICE pose; 0295/0296 with that pose extrapolated along the
#: orbit (sample_images/README.md); all four with a WAC-registered reference pose
REAL = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")
REAL_QUICK = ("AS15-M-0297",)
FRESH_DEPTH_RATIO = 0.1
#: seeds the cluster bootstrap of the recall and precision intervals
BOOTSTRAP_SEED = 0


OVERRIDES: list[str] = []
FIT = [False]  # --fit-confidence: every detection (min_confidence 0) with its features


def settings():
    from pipeline.core.config import load_settings
    from stages.correct import Correct
    from stages.detect import Detect

    return load_settings([], OVERRIDES, stage_configs={"correct": Correct.Config,
                                                 "detect": Detect.Config}, default_file=None)


def run_pipeline(image: Path, out: Path):
    from pipeline.run.runner import run_image
    from stages.correct import Correct
    from stages.detect import Detect

    # force: a code change does not change the stage key, and this measures the code
    res = run_image(image, settings=settings(), out_dir=out, stages=[Correct, Detect], force=True)
    iid = json.loads(image.with_suffix(".json").read_text())["image_id"]
    base = out / iid
    det = base / "02_detect" / "latest"
    cor = base / "01_correct" / "latest"
    if not det.is_dir():  # `latest` may be a one-line file naming the version directory
        det = base / "02_detect" / (base / "02_detect" / "latest").read_text().strip()
        cor = base / "01_correct" / (base / "01_correct" / "latest").read_text().strip()
    rows = list(csv.DictReader(open(det / "craters.csv")))
    uv = np.array([[float(r["u_px"]), float(r["v_px"])] for r in rows]).reshape(-1, 2)
    d = np.array([float(r["diameter_px"]) for r in rows])
    info = json.loads((det / "detect.json").read_text())
    info["_dir"] = det.name
    return res, uv, d, info, cor


def baseline(cor: Path, *, min_diameter_px=6.0, max_diameter_px=400.0):
    """skimage blob_log on the inverted corrected image; returns uv (raw ~ corrected), d, s."""
    from skimage.feature import blob_log

    from pipeline.correct.correction import grid_corrected_to_raw
    from pipeline.io.imageio import read_image

    img, _ = read_image(cor / "corrected.tif")
    small = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
    t0 = time.perf_counter()
    # a crater's shadow is a dark blob of about half its diameter: sigma = D / (4 sqrt 2)
    s_min = min_diameter_px / 2 / (4 * math.sqrt(2))
    s_max = max_diameter_px / 2 / (4 * math.sqrt(2))
    blobs = blob_log(np.clip(-small, 0, None), min_sigma=max(s_min, 0.5), max_sigma=s_max,
                     num_sigma=10, threshold=0.3, overlap=0.5)
    dt = time.perf_counter() - t0
    with np.load(cor / "mapping.npz", allow_pickle=False) as z:
        grid = {k: z[k] for k in z.files}
    uv = np.c_[blobs[:, 1] + 0.5, blobs[:, 0] + 0.5] * 2.0 if len(blobs) else np.zeros((0, 2))
    uv = grid_corrected_to_raw(uv, grid) if len(uv) else uv
    d = blobs[:, 2] * 4 * math.sqrt(2) * 2.0 if len(blobs) else np.zeros(0)
    return uv, d, dt


def sim_truth(folder: Path, iid: str):
    tr = json.loads((folder / f"{iid}.truth.json").read_text())
    cam = camera_from_sidecar(tr["camera"])
    src = tr if "cam_from_world_rotation" in tr else tr["pose"]  # both truth layouts
    R = np.array(src["cam_from_world_rotation"])
    pose = Pose.from_center(R, np.array(src["position_km"]))
    cr = [c for c in tr["craters"] if c["visible"]]
    t_uv = np.array([[c["u_px"], c["v_px"]] for c in cr]).reshape(-1, 2)
    t_d = np.array([c["diameter_px"] for c in cr])
    t_dd = np.array([c["depth_km"] / c["diameter_km"] for c in cr])
    others = [c for c in tr["craters"] if not c["visible"]]
    o_uv = np.array([[c["u_px"], c["v_px"]] for c in others]).reshape(-1, 2)
    o_d = np.array([c["diameter_px"] for c in others])
    from pipeline.geometry.selenography import latlon_to_xyz

    hid = tr.get("hidden_craters") or []
    hfile = tr.get("hidden_craters_file")
    if hfile and (folder / hfile).is_file():  # projected by the simulator itself
        with open(folder / hfile) as fh:
            hr = list(csv.DictReader(fh))
        h_uv = np.array([[float(r["u_px"]), float(r["v_px"])] for r in hr]).reshape(-1, 2)
        h_d = np.array([float(r["diameter_px"]) for r in hr])
    elif hid:
        lat = np.array([h["lat_deg"] for h in hid])
        lon = np.array([h["lon_deg"] for h in hid])
        dk = np.array([h["diameter_km"] for h in hid])
        # on the rendered surface: the DEM height (a sphere would shift oblique projections)
        from pipeline.geometry.dem import open_dem

        dem_name = (tr.get("surface") or {}).get("dem") or "LDEM_4.LBL"
        dem = open_dem(REPO / "data" / "dem" / dem_name)
        h = np.nan_to_num(dem.height_km(lat, lon), nan=0.0)
        X = latlon_to_xyz(lat, lon, h)
        pr = project_craters(cam, pose, X, dk)
        h_uv, h_d = np.c_[pr["u_px"], pr["v_px"]], pr["diameter_px"]
    else:
        h_uv, h_d = np.zeros((0, 2)), np.zeros(0)
    return t_uv, t_d, np.r_[o_uv, h_uv], np.r_[o_d, h_d], (cam.width * cam.height), t_dd


def real_truth(iid: str, reference: str = "truth"):
    """Catalogue craters in the footprint of a real frame, projected with a reference pose:
    ``truth`` (the ISIS SPICE pose) or ``wac_reference`` (the frame registered to the WAC
    mosaic, docs/real-frames.md)."""
    from pipeline.catalogue.catalogue import load_catalogue

    sc = json.loads((REPO / "sample_images" / f"{iid}.json").read_text())
    tr = json.loads((REPO / "sample_images" / f"{iid}.{reference}.json").read_text())
    cam = camera_from_sidecar(sc["camera"])
    R = np.array(tr["cam_from_world_rotation"])
    pose = Pose.from_center(R, np.array(tr["position_km"]))
    cat = load_catalogue()
    idx = cat.within_footprint(camera=cam, pose=pose)
    X = np.c_[cat.column("x_km"), cat.column("y_km"), cat.column("z_km")][idx]
    pr = project_craters(cam, pose, X, cat.column("diameter_km")[idx])
    return np.c_[pr["u_px"], pr["v_px"]], pr["diameter_px"], cam.width * cam.height


def similarity_residual(det_uv, det_d, t_uv, t_d):
    """Median centre error after a RANSAC 2-D similarity between matches (pose error out)."""
    from pipeline.detect.crater_detection import match_craters

    p = match_craters(det_uv, det_d, t_uv, t_d)
    p = p[t_d[p[:, 1]] >= 10] if len(p) else p
    if len(p) < 4:
        return float("nan"), None
    src, dst = t_uv[p[:, 1]].astype(np.float32), det_uv[p[:, 0]].astype(np.float32)
    m, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC,
                                         ransacReprojThreshold=4.0)
    if m is None:
        return float("nan"), None
    res = np.hypot(*((src @ m[:, :2].T + m[:, 2]) - dst).T)
    return float(np.median(res)), m.tolist()


def sun_azimuth_raw(cor: Path) -> float:
    """Direction towards the Sun in the corrected (~ raw) image, deg (``correct``'s value)."""
    return float(json.loads((cor / "mapping.json").read_text())["sun_azimuth_deg"])


def offsets_summary(rows):
    """Pooled along/across-Sun centre offsets (px) of a set's rows, with const + slope * D."""
    al = np.concatenate([r["_off"]["along_px"] for r in rows]) if rows else np.zeros(0)
    ac = np.concatenate([r["_off"]["across_px"] for r in rows]) if rows else np.zeros(0)
    D = np.concatenate([r["_off"]["diameter_px"] for r in rows]) if rows else np.zeros(0)
    out = {"n": int(len(D))}
    if not len(D):
        return out
    out.update(along_median_px=float(np.median(al)), along_mean_px=float(np.mean(al)),
               across_median_px=float(np.median(ac)),
               along_median_pct_d=float(np.median(al / D) * 100))
    if len(D) >= 3 and np.ptp(D) > 0:
        A = np.c_[np.ones_like(D), D]
        for name, y in (("along", al), ("across", ac)):
            c = np.linalg.lstsq(A, y, rcond=None)[0]
            out[f"{name}_const_px"], out[f"{name}_slope"] = float(c[0]), float(c[1])
    by = []
    for lo, hi in ((10, 20), (20, 40), (40, 80), (80, 160), (160, np.inf)):
        sel = (D >= lo) & (D < hi)
        if sel.any():
            by.append({"d_min_px": lo, "n": int(sel.sum()),
                       "along_median_px": float(np.median(al[sel])),
                       "along_median_pct_d": float(np.median(al[sel] / D[sel]) * 100),
                       "across_median_px": float(np.median(ac[sel]))})
    out["bins"] = by
    return out


#: Bins of the simulator's depth/diameter (lower edges), for recall against degradation.
DEPTH_BINS = (0.0, 0.05, 0.08, 0.10, 0.15)


def by_depth_ratio(rows) -> list[dict]:
    """Recall of the truth craters >= 10 px per depth/diameter bin, pooled over ``rows``."""
    dd = np.concatenate([r["_depth"][0] for r in rows]) if rows else np.zeros(0)
    hit = np.concatenate([r["_depth"][1] for r in rows]) if rows else np.zeros(0, bool)
    edges = list(DEPTH_BINS) + [np.inf]
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (dd >= lo) & (dd < hi)
        out.append({"dd_min": lo, "dd_max": hi if np.isfinite(hi) else None, "n_true": int(m.sum()),
                    "recall": float(hit[m].mean()) if m.any() else float("nan")})
    return out


def aggregate(rows):
    keys = ("n_true", "n_det", "tp")
    out = {k: int(sum(r["ours"][k] for r in rows)) for k in keys}
    tp_det = sum(r["ours"]["precision"] * r["ours"]["n_det"] for r in rows
                 if r["ours"]["n_det"])
    out["recall"] = out["tp"] / out["n_true"] if out["n_true"] else float("nan")
    out["precision"] = tp_det / out["n_det"] if out["n_det"] else float("nan")
    rp = out["recall"] + out["precision"]
    out["f1"] = 2 * out["recall"] * out["precision"] / rp if rp > 0 else float("nan")
    # 95 % intervals, whole images resampled (detect_eval.pooled_rate_ci)
    out["recall_ci95"] = pooled_rate_ci([r["ours"]["tp"] for r in rows],
                                        [r["ours"]["n_true"] for r in rows], seed=BOOTSTRAP_SEED)
    out["precision_ci95"] = pooled_rate_ci(
        [np.nan_to_num(r["ours"]["precision"]) * r["ours"]["n_det"] for r in rows],
        [r["ours"]["n_det"] for r in rows], seed=BOOTSTRAP_SEED)
    for k in ("centre_err_px_median", "diameter_err_pct_median"):
        # (the median of the per-image medians, beside the pooled headline numbers)
        out[k + "_of_images"] = float(np.nanmedian([r["ours"][k] for r in rows]))
    # pooled over every matched truth crater of the set: the headline numbers
    ce = np.concatenate([np.asarray(r["ours"]["centre_err_px"]) for r in rows])
    de = np.concatenate([np.asarray(r["ours"]["diameter_err_pct"]) for r in rows])
    out["n_matched"] = int(len(ce))
    out["centre_err_px_median"] = float(np.median(ce)) if len(ce) else float("nan")
    out["centre_err_px_p90"] = float(np.percentile(ce, 90)) if len(ce) else float("nan")
    out["diameter_err_pct_median"] = float(np.median(np.abs(de))) if len(de) else float("nan")
    nb = len(rows[0]["ours"]["bins"])
    bins = []
    for b in range(nb):
        nt = sum(r["ours"]["bins"][b]["n_true"] for r in rows)
        nd = sum(r["ours"]["bins"][b]["n_det"] for r in rows)
        rt = sum(r["ours"]["bins"][b]["n_true"] * np.nan_to_num(r["ours"]["bins"][b]["recall"])
                 for r in rows)
        pd = sum(r["ours"]["bins"][b]["n_det"] *
                 np.nan_to_num(r["ours"]["bins"][b]["precision"]) for r in rows)
        rec = rt / nt if nt else float("nan")
        pre = pd / nd if nd else float("nan")
        bins.append({"d_min_px": rows[0]["ours"]["bins"][b]["d_min_px"], "n_true": nt,
                     "n_det": nd, "recall": rec, "precision": pre,
                     "f1": 2 * rec * pre / (rec + pre) if nt and nd and rec + pre > 0
                     else float("nan")})
    out["bins"] = bins
    bl = [r["baseline"] for r in rows]
    btp = sum(b["tp"] for b in bl)
    bnd = sum(b["n_det"] for b in bl)
    bpd = sum(b["precision"] * b["n_det"] for b in bl if b["n_det"])
    brec = btp / out["n_true"] if out["n_true"] else float("nan")
    bpre = bpd / bnd if bnd else float("nan")
    out["baseline"] = {"recall": brec, "precision": bpre,
                       "f1": 2 * brec * bpre / (brec + bpre) if brec + bpre > 0 else float("nan")}
    out["s_per_mpx"] = float(np.median([r["s_per_mpx"] for r in rows]))
    out["baseline_s_per_mpx"] = float(np.median([r["baseline_s_per_mpx"] for r in rows]))
    out["f1_ratio_vs_baseline"] = out["f1"] / out["baseline"]["f1"] \
        if out["baseline"]["f1"] and np.isfinite(out["baseline"]["f1"]) else float("nan")
    return out


def current_suite(suite: str, *, n: int, seed: int, folder: Path, suites_path=None,
                  overrides=None) -> list[dict]:
    """The index rows of a rendered suite in ``folder``, rendered again when absent or made
    by another simulator (:func:`pipeline.simulate.simulate.suite_is_current`)."""
    from pipeline.simulate.simulate import render_suite, suite_is_current

    index = folder / "index.json"
    if not suite_is_current(index, n=n, suites_path=suites_path):
        render_suite(suite, n=n, seed=seed, out=folder, overrides=overrides, path=suites_path)
    return json.loads(index.read_text())["images"][:n]


def run_simulated(folder: Path, row: dict, suite: str, cache: Path) -> dict:
    """correct + detect on one simulated frame, scored against its truth."""
    image = folder / row["image"]
    res, uv, d, info, cor = run_pipeline(image, cache / "runs")
    t_uv, t_d, x_uv, x_d, npx, t_dd = sim_truth(folder, row["image_id"])
    ours = score(uv, d, t_uv, t_d, extra_uv=x_uv, extra_d=x_d)
    # the same, recall over the fresher craters only (depth/diameter >= 0.1; the
    # simulator's population includes very shallow, barely visible ones)
    fresh = t_dd >= FRESH_DEPTH_RATIO
    ours_fresh = score(uv, d, t_uv[fresh], t_d[fresh],
                       extra_uv=np.r_[x_uv, t_uv[~fresh]], extra_d=np.r_[x_d, t_d[~fresh]])
    off = sun_frame_offsets(uv, d, t_uv, t_d, sun_azimuth_deg=sun_azimuth_raw(cor))
    big = t_d >= 10
    hit = np.zeros(len(t_d), bool)
    hit[np.asarray(ours["matched_true"], int)] = True
    b_uv, b_d, b_dt = baseline(cor)
    base = score(b_uv, b_d, t_uv, t_d, extra_uv=x_uv, extra_d=x_d)
    fit = None
    if FIT[0]:
        from pipeline.evaluate.detect_eval import detection_labels

        lab, _ = detection_labels(uv, d, t_uv, t_d, extra_uv=x_uv, extra_d=x_d)
        X = confidence_features_of_run(cor.parent.parent / "02_detect" / info["_dir"],
                                       settings().section("detect").amplitude_ref)
        fit = (X[d >= 10], lab[d >= 10])
    print(f"{row['image_id']}: recall {ours['recall']:.2f} precision "
          f"{ours['precision']:.2f} centre {ours['centre_err_px_median']:.2f} px "
          f"diam {ours['diameter_err_pct_median']:.1f} % along-Sun "
          f"{off['along_median_px']:+.2f} px (baseline F1 {base['f1']:.2f})", flush=True)
    return {"suite": suite, "image_id": row["image_id"], "status": res.status,
            "sun_elevation_deg": row["sun_elevation_deg"], "gsd_km": row.get("gsd_km"),
            "ours": ours, "ours_fresh": {k: ours_fresh[k] for k in
                                         ("n_true", "tp", "recall", "precision",
                                          "centre_err_px")},
            "sun_offsets": {k: v for k, v in off.items() if not isinstance(v, np.ndarray)},
            "_off": off, "_depth": (t_dd[big], hit[big]),
            "baseline": base, "s_per_mpx": info["detect_s"] / (npx / 1e6),
            "baseline_s_per_mpx": b_dt / (npx / 1e6), "warnings": info["warnings"],
            "_fit": fit}


def confidence_features_of_run(det_dir: Path, amplitude_ref: float):
    """Design matrix of :func:`pipeline.detect.crater_detection.rim_confidence` from a
    craters.csv."""
    from pipeline.detect.crater_detection import confidence_features

    rows = list(csv.DictReader(open(det_dir / "craters.csv")))

    def col(name):
        return np.array([float(r[name]) for r in rows])

    if not rows:
        return np.zeros((0, 12))
    return confidence_features(
        ncc=col("ncc"), agreement=col("rim_agreement"),
        amplitude=col("amplitude") / amplitude_ref, vote=col("vote"),
        diameter_px=col("diameter_px"), from_votes=col("from_votes"),
        balance=col("rim_balance"), contrast=col("rim_contrast"))


def fit_confidence(rows) -> dict:
    """Refit :data:`pipeline.detect.crater_detection.CONFIDENCE_WEIGHTS` on these frames'
    detections.

    ``rows`` are results of :func:`run_simulated` of a run at ``min_confidence`` 0 (the
    ``--fit-confidence`` mode): every detection of at least 10 px, labelled 1 when it
    matches a visible catalogue crater or a hidden (distractor) one one-to-one
    (:func:`pipeline.evaluate.detect_eval.detection_labels`, as
    :func:`pipeline.evaluate.detect_eval.score`).
    """
    from pipeline.detect.crater_detection import CONFIDENCE_FEATURES, CONFIDENCE_WEIGHTS
    from pipeline.evaluate.detect_eval import fit_logistic

    X = np.concatenate([r["_fit"][0] for r in rows])
    lab = np.concatenate([r["_fit"][1] for r in rows])
    y = (lab > 0).astype(float)
    n_true = sum(r["ours"]["n_true"] for r in rows)
    w = fit_logistic(X, y)
    table = []
    for name, ww in (("current", np.asarray(CONFIDENCE_WEIGHTS)), ("refit", w)):
        p = 1.0 / (1.0 + np.exp(-(X @ ww)))
        for thr in (0.3, 0.4, 0.5, 0.6, 0.7):
            m = p >= thr
            table.append({"weights": name, "threshold": thr, "n": int(m.sum()),
                          "precision": float(y[m].mean()) if m.any() else float("nan"),
                          "recall": float(np.sum(m & (lab == 1)) / n_true)
                          if n_true else float("nan")})
    print("refit CONFIDENCE_WEIGHTS = (" + ", ".join(f"{v:.3f}" for v in w) + ")")
    for t in table:
        print(f"  {t['weights']:7s} >= {t['threshold']:.1f}: {t['n']} kept, precision "
              f"{t['precision']:.3f}, recall {t['recall']:.3f}")
    return {"features": list(CONFIDENCE_FEATURES), "weights": [float(v) for v in w],
            "n": int(len(y)), "n_positive": int(y.sum()), "table": table}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "detect.json"))
    ap.add_argument("--quick", action="store_true",
                    help="2 simulated images of 384 px, 1 low-Sun one of 768 px + 1 real "
                         "frame (< 60 s)")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--cache", default=str(REPO / "bench" / "results" / "tmp" / "detect"))
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="configuration override (as selenofix run --set)")
    ap.add_argument("--fit-confidence", action="store_true",
                    help="also refit the confidence model on the simulated frames of this "
                         "seed (use a seed other than the benchmark's 5) and print it")
    args = ap.parse_args(argv)
    OVERRIDES[:] = args.set
    FIT[0] = args.fit_confidence
    if args.fit_confidence:
        OVERRIDES.append("detect.min_confidence=0.0")
    cv2.setNumThreads(1)
    cache = Path(args.cache)
    plan = QUICK if args.quick else FULL
    overrides = {"width": 384, "height": 384} if args.quick else None
    results = {"simulated": [], "real": [], "real_wac": [], "quick": args.quick,
               "seed": args.seed}
    t_all = time.perf_counter()
    sets = [("simulated", plan, None)]
    sets.append(("lowsun", QUICK_LOWSUN if args.quick else FULL_LOWSUN, LOWSUN_FILE))
    results["lowsun"] = []
    for set_name, set_plan, suite_file in sets:
        for suite, n in set_plan.items():
            # (the low-Sun frames keep their 768 px in --quick too: a 384 px one has
            # almost no catalogue craters)
            small = args.quick and set_name == "simulated"
            tag = 'q384' if small else ('q768' if args.quick else 'f')
            folder = cache / f"{suite}-{args.seed}-{tag}"
            for row in current_suite(suite, n=n, seed=args.seed, folder=folder,
                                     suites_path=suite_file,
                                     overrides=overrides if small else None):
                results[set_name].append(run_simulated(folder, row, suite, cache))
    for iid in REAL_QUICK if args.quick else REAL:
        image = REPO / "sample_images" / f"{iid}.png"
        res, uv, d, info, cor = run_pipeline(image, cache / "runs")
        t_uv, t_d, npx = real_truth(iid)
        ours = score(uv, d, t_uv, t_d)
        b_uv, b_d, b_dt = baseline(cor)
        base = score(b_uv, b_d, t_uv, t_d)
        sim_res, sim_m = similarity_residual(uv, d, t_uv, t_d)
        ours["centre_err_px_after_similarity"] = sim_res
        off = sun_frame_offsets(uv, d, t_uv, t_d, sun_azimuth_deg=sun_azimuth_raw(cor))
        results["real"].append({"image_id": iid, "status": res.status, "ours": ours,
                                "sun_offsets": {k: v for k, v in off.items()
                                                if not isinstance(v, np.ndarray)},
                                "_off": off,
                                "baseline": base, "similarity": sim_m,
                                "s_per_mpx": info["detect_s"] / (npx / 1e6),
                                "baseline_s_per_mpx": b_dt / (npx / 1e6)})
        w_uv, w_d, _ = real_truth(iid, "wac_reference")
        results["real_wac"].append({"image_id": iid, "ours": score(uv, d, w_uv, w_d),
                                    "baseline": score(b_uv, b_d, w_uv, w_d),
                                    "s_per_mpx": info["detect_s"] / (npx / 1e6),
                                    "baseline_s_per_mpx": b_dt / (npx / 1e6)})
        print(f"{iid}: recall {ours['recall']:.2f} (n={ours['n_true']}) centre "
              f"{ours['centre_err_px_median']:.1f} px raw, {sim_res:.2f} px after similarity",
              flush=True)
    if args.fit_confidence:
        results["confidence_fit"] = fit_confidence(results["simulated"] + results["lowsun"])
    for k in ("simulated", "lowsun"):
        for r in results[k]:
            r.pop("_fit", None)
    results["summary"] = {"simulated": aggregate(results["simulated"]),
                          "lowsun": aggregate(results["lowsun"]),
                          "real": aggregate(results["real"]),
                          "real_wac": aggregate(results["real_wac"])}
    for k in ("simulated", "lowsun"):
        results["summary"][k]["by_depth_ratio"] = by_depth_ratio(results[k])
    results["sun_offsets"] = {k: offsets_summary(results[k])
                              for k in ("simulated", "lowsun", "real")}
    for k in ("simulated", "lowsun", "real"):
        for r in results[k]:
            r.pop("_off", None)
            r.pop("_depth", None)
    fr = [r["ours_fresh"] for r in results["simulated"]]
    n_f = sum(x["n_true"] for x in fr)
    results["summary"]["simulated"]["recall_fresh"] = (sum(x["tp"] for x in fr) / n_f
                                                       if n_f else float("nan"))
    results["summary"]["simulated"]["n_true_fresh"] = n_f
    ce_f = np.concatenate([np.asarray(x["centre_err_px"]) for x in fr]) if fr else np.zeros(0)
    results["summary"]["simulated"]["centre_err_px_median_fresh"] = (
        float(np.median(ce_f)) if len(ce_f) else float("nan"))
    for k in ("simulated", "lowsun", "real", "real_wac"):
        for r in results[k]:
            for part in ("ours", "baseline", "ours_fresh"):
                for a in ("centre_err_px", "diameter_err_pct", "matched_true"):
                    if part in r:
                        r[part].pop(a, None)
    results["summary"]["real"]["centre_err_px_after_similarity"] = float(np.nanmedian(
        [r["ours"]["centre_err_px_after_similarity"] for r in results["real"]]))
    results["wall_s"] = time.perf_counter() - t_all
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(jsonable(results), indent=1) + "\n")
    s = results["summary"]
    for name in ("simulated", "lowsun", "real", "real_wac"):
        a = s[name]
        print(f"{name}: recall {a['recall']:.3f} precision {a['precision']:.3f} F1 {a['f1']:.3f}"
              f" | centre {a['centre_err_px_median']:.2f} px | diam "
              f"{a['diameter_err_pct_median']:.2f} % | {a['s_per_mpx']:.2f} s/Mpx | "
              f"baseline F1 {a['baseline']['f1']:.3f}")
        o = results["sun_offsets"].get(name, {"n": 0})
        if o["n"]:
            print(f"  along-Sun offset: median {o['along_median_px']:+.2f} px "
                  f"({o['along_median_pct_d']:+.2f} % of D), const "
                  f"{o.get('along_const_px', float('nan')):+.2f} px + "
                  f"{o.get('along_slope', float('nan')):+.4f} D; across median "
                  f"{o['across_median_px']:+.2f} px (n={o['n']})")
    return 0


def jsonable(o):
    """A results tree as JSON values: arrays and numpy scalars as lists and numbers, a
    non-finite float as null."""
    if isinstance(o, dict):
        return {k: jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


if __name__ == "__main__":
    raise SystemExit(main())
