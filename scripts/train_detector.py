"""Train the learned crater detector from scratch and ship it (``make train-detector``).

Renders the training and tuning views (:mod:`pipeline.evaluate.detector_training`; cached in
``--cache`` by what made them), trains the U-Net on one CPU thread (seeded: the same command
gives the same weights on the same machine), keeps the step with the lowest tuning loss,
exports it to ONNX (checked against torch through OpenCV's ``dnn``), tunes the confidence
threshold on the tuning views, and writes into ``--out``:

* ``crater_unet.onnx`` (the network :mod:`pipeline.detect.learned` runs),
* ``crater_unet.pt`` (the torch state dict),
* ``crater_unet.json`` (the card's numbers: threshold, seed, command, data, history),

and the learning curve to ``docs/img/detector_learning_curve.png``.

Usage::

    python scripts/train_detector.py [--seed 25] [--steps 3000] [--quick]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.evaluate import detector_training as dt  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=dt.TrainConfig.seed)
    ap.add_argument("--steps", type=int, default=dt.TrainConfig.steps)
    ap.add_argument("--n-sim", type=int, default=dt.TrainConfig.n_sim)
    ap.add_argument("--n-wac", type=int, default=dt.TrainConfig.n_wac)
    ap.add_argument("--quick", action="store_true",
                    help="a tiny run (4 + 4 views, 40 steps) into bench/results/tmp/ to debug")
    ap.add_argument("--out", default=None, help="model folder (default data/models)")
    ap.add_argument("--figure", default=None,
                    help="learning-curve PNG (default docs/img/detector_learning_curve.png)")
    ap.add_argument("--cache", default=str(REPO / "bench" / "results" / "tmp" /
                                           "detector_training"))
    args = ap.parse_args(argv)
    cfg = dt.TrainConfig(seed=args.seed, steps=args.steps, n_sim=args.n_sim, n_wac=args.n_wac)
    out = Path(args.out) if args.out else REPO / "data" / "models"
    fig = Path(args.figure) if args.figure else REPO / "docs" / "img" / \
        "detector_learning_curve.png"
    if args.quick:
        cfg = replace(cfg, n_sim=4, n_wac=4, n_tune_sim=2, n_tune_wac=2, sim_px=256,
                      wac_px=256, steps=40, eval_every=10)
        out = Path(args.out) if args.out else REPO / "bench" / "results" / "tmp" / "quick_model"
        fig = out / "detector_learning_curve.png"
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(cfg.threads)
    t0 = time.perf_counter()
    train_views, tune_views, train_levels, tune_levels = dt.build_dataset(cfg, Path(args.cache))
    t_data = time.perf_counter() - t0
    print(f"{len(train_views)} training views ({len(train_levels)} levels), "
          f"{len(tune_views)} tuning views, {t_data:.0f} s", flush=True)
    model, hist = dt.train(cfg, train_levels, tune_levels)
    out.mkdir(parents=True, exist_ok=True)
    onnx_path = out / "crater_unet.onnx"
    torch.save(model.state_dict(), out / "crater_unet.pt")
    err = dt.export_onnx(model, onnx_path)
    tuned = dt.tune_threshold(tune_views, onnx_path)
    n_pos = {k: int(sum(v["positive"].sum() for v in train_views if v["kind"] == k))
             for k in ("sim", "wac")}
    card = {
        "schema": "selenofix.detector-model/1",
        "threshold": tuned["threshold"], "threshold_table": tuned["table"],
        "seed": cfg.seed,
        "command": ("make train-detector" if not args.quick else
                    "python scripts/train_detector.py --quick") +
                   (f" (python scripts/train_detector.py --seed {cfg.seed} --steps "
                    f"{cfg.steps} --n-sim {cfg.n_sim} --n-wac {cfg.n_wac})"),
        "config": asdict(cfg),
        "band_px": list(dt.BAND_PX), "onnx_vs_torch_max_abs": err,
        "onnx_sha256": hashlib.sha256(onnx_path.read_bytes()).hexdigest(),
        "data": {"train_views": {k: sum(v["kind"] == k for v in train_views)
                                 for k in ("sim", "wac")},
                 "train_levels": len(train_levels), "tune_views": len(tune_views),
                 "train_labelled_craters": n_pos,
                 "rules": {"forbidden_boxes_lon_lon_lat_lat": dt.FORBIDDEN_BOXES,
                           "validation_box": dt.VALIDATION_BOX, "tuning_box": dt.TUNING_BOX,
                           "train_lon_ranges": dt.TRAIN_LON_RANGES,
                           "apollo_frames": "never read by the training"},
                 "render_s": round(t_data, 1)},
        "history": hist,
        "torch": torch.__version__,
    }
    (out / "crater_unet.json").write_text(json.dumps(card, indent=1) + "\n")
    dt.learning_curve_figure(hist, fig)
    print(f"trained {cfg.steps} steps in {hist['seconds']:.0f} s (best step "
          f"{hist.get('best_step')}), {hist['n_parameters']} parameters, ONNX vs torch "
          f"{err:.2e}; threshold {tuned['threshold']}: " +
          ", ".join(f"{r['threshold']}: R {r['recall']:.2f} P {r['precision']:.2f}"
                    for r in tuned["table"]), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
