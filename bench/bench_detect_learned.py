"""Benchmark of the learned crater detector beside the classic one, in one run.

Each image goes through stage ``correct`` and the classic ``detect`` (``bench_detect``'s
``run_pipeline``); the learned detector (:mod:`pipeline.detect.learned`) runs on the same
corrected image and mask, and its centres go back to the raw image through the same
``mapping.npz``. Both are scored by :func:`pipeline.evaluate.detect_eval.score` (craters
>= 10 px) on three sets:

* ``simulated``: the simulator's ``maria`` and ``highlands`` suites at the held-out seed 5
  (``bench_detect``'s; no training view used it), truth = the visible catalogue craters, the
  other drawn craters not counted as false detections;
* ``wac``: views of the WAC mosaic draped on LOLA inside the validation box of
  :mod:`pipeline.evaluate.detector_training` (no training or tuning view touched it), truth =
  the Head et al. 2010 craters >= 10 px, the LROC 5-20 km craters not counted as false; the
  classic detector takes the Sun from the image (the mosaic mixes Suns);
* ``apollo``: AS15-M-0295..0298, truth = catalogue craters projected at the WAC-registered
  reference poses (``sample_images/*.wac_reference.json``); never used by the training.

Time: each detector's seconds per megapixel of the corrected image, one thread (wall: the
classic one's ``detect_s`` of its stage; the learned one wall and CPU time, the CPU time
being what one core costs on a machine shared with other jobs).

Usage::

    python bench/bench_detect_learned.py [--out bench/results/detect_learned.json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import bench_detect as bd  # noqa: E402

from pipeline.evaluate.detect_eval import score  # noqa: E402

SIM = {"maria": 4, "highlands": 4}
SIM_QUICK = {"maria": 1}
N_WAC, N_WAC_QUICK = 12, 2
#: thresholds of the learned detector's precision/recall table (detections filtered by
#: confidence: duplicates are suppressed only by more confident ones, so this equals a run
#: at each threshold)
THRESHOLDS = (0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
WAC_SEED = 5
WAC_PX = 384


def learned_on_corrected(cor: Path, *, min_diameter_px: float = 6.0,
                         backend: str = "opencv"):
    """The learned detector on a ``correct`` folder's image; centres in raw pixels."""
    from pipeline.correct.correction import grid_corrected_to_raw
    from pipeline.detect.learned import detect_craters_learned
    from pipeline.io.imageio import read_image

    img, _ = read_image(cor / "corrected.tif")
    mask, _ = read_image(cor / "mask.tif")
    valid = mask > 0
    t0, c0 = time.perf_counter(), time.process_time()
    c = detect_craters_learned(np.where(valid, img, np.nan), mask=valid,
                               min_diameter_px=min_diameter_px, backend=backend,
                               threshold=min(THRESHOLDS))
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    with np.load(cor / "mapping.npz", allow_pickle=False) as z:
        grid = {k: z[k] for k in z.files}
    uv = np.c_[c.u_px, c.v_px]
    uv = grid_corrected_to_raw(uv, grid) if len(uv) else uv.reshape(0, 2)
    return uv, c.diameter_px, (dt, cpu, c.confidence), img.size


def learned_scores(uv, d, t_le, t_uv, t_d, **kw):
    """Score at the model's threshold and the counts of the precision/recall table."""
    from pipeline.detect.learned import model_info

    conf = t_le[2]
    table = {}
    for th in THRESHOLDS:
        k = conf >= th
        s = score(uv[k], d[k], t_uv, t_d, **kw)
        table[th] = {"tp": s["tp"], "n_true": s["n_true"], "n_det": s["n_det"],
                     "tp_det": round((s["precision"] if s["n_det"] else 0.0) * s["n_det"])}
    k = conf >= float(model_info()["threshold"])
    return score(uv[k], d[k], t_uv, t_d, **kw), table


def _entry(set_name, iid, cl, le, t_cl, t_le, npx, **extra):
    (t_le, cpu_le, _) = t_le
    le, table = le
    drop = ("centre_err_px", "diameter_err_pct", "matched_true")
    return {"set": set_name, "image_id": iid, **extra,
            "classic": {k: v for k, v in cl.items() if k not in drop},
            "learned": {k: v for k, v in le.items() if k not in drop},
            "_ce": (cl["centre_err_px"], le["centre_err_px"]),
            "classic_s_per_mpx": t_cl / (npx / 1e6), "learned_s_per_mpx": t_le / (npx / 1e6),
            "learned_cpu_s_per_mpx": cpu_le / (npx / 1e6), "learned_table": table}


def pooled(rows, which: str) -> dict:
    """Recall, precision, F1 pooled over images; median centre error; median s per Mpx."""
    tp = sum(r[which]["tp"] for r in rows)
    nt = sum(r[which]["n_true"] for r in rows)
    nd = sum(r[which]["n_det"] for r in rows)
    td = sum(round((r[which]["precision"] or 0.0) * r[which]["n_det"])
             if r[which]["n_det"] else 0 for r in rows)
    rec = tp / nt if nt else float("nan")
    prec = td / nd if nd else float("nan")
    ce = np.concatenate([r["_ce"][0 if which == "classic" else 1] for r in rows]) \
        if rows else np.zeros(0)
    return {"n_images": len(rows), "n_true": nt, "n_det": nd, "recall": rec, "precision": prec,
            "f1": 2 * rec * prec / (rec + prec) if nt and nd and rec + prec > 0 else float("nan"),
            "centre_err_px_median": float(np.median(ce)) if len(ce) else float("nan"),
            "s_per_mpx_median": float(np.median([r[f"{which}_s_per_mpx"] for r in rows]))
            if rows else float("nan"),
            "cpu_s_per_mpx_median": float(np.median([r["learned_cpu_s_per_mpx"] for r in rows]))
            if rows and which == "learned" else None,
            "recall_per_image": [r[which]["recall"] for r in rows]}


def wac_views(n: int, cache: Path) -> list[tuple[Path, str, list]]:
    """Rendered WAC validation views (cached): image path, id, truth rows."""
    from pipeline.evaluate.detector_training import assert_view_allowed, sample_view
    from pipeline.simulate import simulate as sim

    out = []
    folder = cache / f"wac-validate-{WAC_SEED}-{WAC_PX}-{sim.simulator_fingerprint()}"
    for i in range(n):
        scene, cfg = sample_view("wac", "validate", i, seed=WAC_SEED, size_px=WAC_PX)
        assert_view_allowed(sim.make_camera(cfg), sim.scene_pose(scene), role="validate")
        png = folder / f"{scene.image_id}.png"
        if not png.is_file() or not png.with_suffix(".truth.json").is_file():
            folder.mkdir(parents=True, exist_ok=True)
            sim.write_rendering(sim.render_scene(scene, cfg), folder)
        tr = json.loads(png.with_suffix(".truth.json").read_text())
        out.append((png, scene.image_id, tr["craters"]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "detect_learned.json"))
    ap.add_argument("--quick", action="store_true", help="1 simulated, 2 WAC, 1 Apollo frame")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--cache", default=str(REPO / "bench" / "results" / "tmp" / "detect"))
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    cache = Path(args.cache)
    rows = []
    t_all = time.perf_counter()
    for suite, n in (SIM_QUICK if args.quick else SIM).items():
        folder = cache / f"{suite}-{args.seed}-f"
        for row in bd.current_suite(suite, n=n, seed=args.seed, folder=folder):
            res, uv, d, info, cor = bd.run_pipeline(folder / row["image"], cache / "runs")
            t_uv, t_d, x_uv, x_d, npx, _ = bd.sim_truth(folder, row["image_id"])
            l_uv, l_d, t_le, npx_c = learned_on_corrected(cor)
            rows.append(_entry("simulated", row["image_id"],
                               score(uv, d, t_uv, t_d, extra_uv=x_uv, extra_d=x_d),
                               learned_scores(l_uv, l_d, t_le, t_uv, t_d, extra_uv=x_uv,
                                              extra_d=x_d),
                               info["detect_s"], t_le, npx_c, suite=suite,
                               sun_elevation_deg=row["sun_elevation_deg"]))
            _print(rows[-1])
    bd.OVERRIDES[:] = ["detect.sun_azimuth=image"]
    for png, iid, craters in wac_views(N_WAC_QUICK if args.quick else N_WAC, cache):
        res, uv, d, info, cor = bd.run_pipeline(png, cache / "runs")
        head = [c for c in craters if c["visible"] and c["source"] == "head2010"]
        other = [c for c in craters if c not in head]
        t_uv = np.array([[c["u_px"], c["v_px"]] for c in head]).reshape(-1, 2)
        t_d = np.array([c["diameter_px"] for c in head])
        x_uv = np.array([[c["u_px"], c["v_px"]] for c in other]).reshape(-1, 2)
        x_d = np.array([c["diameter_px"] for c in other])
        l_uv, l_d, t_le, npx_c = learned_on_corrected(cor)
        rows.append(_entry("wac", iid, score(uv, d, t_uv, t_d, extra_uv=x_uv, extra_d=x_d),
                           learned_scores(l_uv, l_d, t_le, t_uv, t_d, extra_uv=x_uv,
                                          extra_d=x_d),
                           info["detect_s"], t_le, npx_c))
        _print(rows[-1])
    bd.OVERRIDES[:] = []
    for iid in bd.REAL_QUICK if args.quick else bd.REAL:
        res, uv, d, info, cor = bd.run_pipeline(REPO / "sample_images" / f"{iid}.png",
                                                cache / "runs")
        w_uv, w_d, _ = bd.real_truth(iid, "wac_reference")
        l_uv, l_d, t_le, npx_c = learned_on_corrected(cor)
        rows.append(_entry("apollo", iid, score(uv, d, w_uv, w_d),
                           learned_scores(l_uv, l_d, t_le, w_uv, w_d),
                           info["detect_s"], t_le, npx_c))
        _print(rows[-1])
    summary = {s: {w: pooled([r for r in rows if r["set"] == s], w)
                   for w in ("classic", "learned")} for s in ("simulated", "wac", "apollo")}
    for name in summary:
        sel = [r for r in rows if r["set"] == name]
        tab = []
        for th in THRESHOLDS:
            c = {k: sum(r["learned_table"][th][k] for r in sel)
                 for k in ("tp", "n_true", "n_det", "tp_det")}
            tab.append({"threshold": th,
                        "recall": c["tp"] / c["n_true"] if c["n_true"] else float("nan"),
                        "precision": c["tp_det"] / c["n_det"] if c["n_det"] else float("nan")})
        summary[name]["learned_by_threshold"] = tab
    for r in rows:
        r.pop("_ce")
        r["learned_table"] = {str(k): v for k, v in r["learned_table"].items()}
    from pipeline.detect.learned import MODEL_PATH, model_info

    card = model_info()
    result = {"quick": args.quick, "seed": args.seed, "wac_seed": WAC_SEED,
              "model": str(MODEL_PATH.relative_to(REPO)), "model_sha256": card.get("onnx_sha256"),
              "threshold": card.get("threshold"), "summary": summary, "images": rows,
              "wall_s": round(time.perf_counter() - t_all, 1)}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(bd.jsonable(result), indent=1) + "\n")
    for s, v in summary.items():
        print(f"{s}: learned by threshold " + ", ".join(
            f"{t['threshold']}: R {t['recall']:.3f} P {t['precision']:.3f}"
            for t in v["learned_by_threshold"]))
        for w in ("classic", "learned"):
            a = v[w]
            print(f"{s:9s} {w:7s}: recall {a['recall']:.3f} precision {a['precision']:.3f} "
                  f"F1 {a['f1']:.3f} centre {a['centre_err_px_median']:.2f} px "
                  f"{a['s_per_mpx_median']:.2f} s/Mpx (n_true {a['n_true']}, "
                  f"{a['n_images']} images)")
    return 0



def _print(r):
    c, le = r["classic"], r["learned"]

    def f(x):
        return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.2f}"

    print(f"{r['set']} {r['image_id']}: classic R {f(c['recall'])} P {f(c['precision'])} | "
          f"learned R {f(le['recall'])} P {f(le['precision'])} (n_true {c['n_true']}) "
          f"{r['learned_s_per_mpx']:.2f} s/Mpx ({r['learned_cpu_s_per_mpx']:.2f} CPU)",
          flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
