"""The Sun's azimuth from the image alone (lost in space): accuracy and time.

``pipeline.detect.crater_detection.estimate_sun_azimuth`` as stage ``detect`` runs it when the
attitude is unknown, on the corrected frames of

* the four real Apollo 15 frames (``sample_images``; stage ``correct`` is run here), and
* the first ``--n`` renders of four rendered suites, from ``bench_fix.py --sim-cache``'s
  folder (``bench/results/tmp/fix_sim``: its renders and ``correct`` results are reused when
  current, rendered and computed there otherwise; about 7 s per frame),

in two ways in the same run: the default (the detector at the two ends of the shading axis)
and the baseline ``axis_min_coherence=inf`` (the detector at 12 evenly spaced azimuths).
The error is against the azimuth that ``correct`` computes from the frame's prior pose (the
sidecar's: SPICE-based for the real frames, 1 deg off the truth for the rendered ones). The
frames are corrected with that prior's attitude; lost in space, ``correct`` skips only the
photometric angle factor, which is smooth over the frame.

Usage: ``python bench/bench_sun_azimuth.py --out bench/results/sun_azimuth.json [--quick]
[--n N]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "bench" / "results" / "tmp" / "fix_sim"
SUITES = ("highlands", "maria", "trn", "trn_dense")
VARIANTS = {"axis": {}, "12_azimuths": {"axis_min_coherence": float("inf")}}


def rendered(suite: str, n: int, cache: Path) -> list[Path]:
    """The first ``n`` renders of ``suite`` (seed 0) in ``cache/img``, rendered there when
    they are missing or another simulator's (its fingerprint differs; as ``bench_fix.py``
    does)."""
    from pipeline.cli.main import main as cli_main
    from pipeline.simulate.simulate import suite_is_current

    img = cache / "img"
    pngs = sorted(img.glob(f"{suite}-0-*.png"))[:n]
    stamp = img / f"{suite}-0.index.json"
    if len(pngs) < n or not suite_is_current(stamp, n=n):
        cli_main(["simulate", "suite", suite, "--n", str(n), "--seed", "0", "--out", str(img)])
        shutil.copyfile(img / "index.json", stamp)
        pngs = sorted(img.glob(f"{suite}-0-*.png"))[:n]
    return pngs


def corrected_frames(n: int, tmp: Path, cache: Path) -> list[tuple[str, Path]]:
    """(image id, folder of its current ``correct`` result) for the real frames (corrected
    into ``tmp``) and the renders (corrected into ``cache/out``, where a current result is
    reused)."""
    from pipeline.cli.main import main as cli_main

    out = []
    for png in sorted((ROOT / "sample_images").glob("AS15-M-*.png")):
        cli_main(["run", str(png), "--out", str(tmp), "--to", "correct", "--no-report",
                  "--quiet"])
        out.append((png.stem, tmp / png.stem / "01_correct" / "latest"))
    for suite in SUITES:
        for png in rendered(suite, n, cache):
            cli_main(["run", str(png), "--out", str(cache / "out"), "--to", "correct",
                      "--no-report", "--quiet"])
            out.append((png.stem, cache / "out" / png.stem / "01_correct" / "latest"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "sun_azimuth.json"))
    ap.add_argument("--quick", action="store_true", help="real frames and 2 per suite")
    ap.add_argument("--n", type=int, default=16, help="rendered frames per suite")
    ap.add_argument("--cache", default=str(CACHE),
                    help="renders and their runs, shared with bench_fix.py --sim-cache")
    args = ap.parse_args(argv)
    from pipeline.detect.crater_detection import estimate_sun_azimuth, shading_axis
    from pipeline.io.imageio import read_image

    tmp = Path(tempfile.mkdtemp(prefix="bench_sun_azimuth_"))
    rows = []
    try:
        for iid, cor in corrected_frames(2 if args.quick else args.n, tmp,
                                         Path(args.cache)):
            img, _ = read_image(cor / "corrected.tif")
            mask, _ = read_image(cor / "mask.tif")
            meta = json.loads((cor / "mapping.json").read_text())
            az, el = float(meta["sun_azimuth_deg"]), float(meta["sun_elevation_deg"])
            valid = (mask > 0) & np.isfinite(img)
            image = np.where(valid, img, np.nan)
            axis, coherence = shading_axis(image, valid)
            row = {"image_id": iid, "sun_azimuth_deg": az, "sun_elevation_deg": el,
                   "axis_error_deg": float((axis - az + 90) % 180 - 90),
                   "coherence": coherence}
            for name, kw in VARIANTS.items():
                t0 = time.perf_counter()
                est, tried, scores = estimate_sun_azimuth(image, sun_elevation_deg=el,
                                                          mask=valid, **kw)
                row[name] = {"error_deg": float((est - az + 180) % 360 - 180),
                             "time_s": time.perf_counter() - t0, "n_tried": len(tried),
                             "scores": [round(float(s), 3) for s in scores]}
            rows.append(row)
            print(f"{iid}: axis {row['axis_error_deg']:+.1f} deg (coherence {coherence:.2f}); "
                  + "; ".join(f"{k} {row[k]['error_deg']:+.1f} deg in {row[k]['time_s']:.2f} s"
                              for k in VARIANTS), flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    def stats(errs, times):
        e = np.abs(errs)
        return {"median_error_deg": float(np.median(e)),
                "p90_error_deg": float(np.percentile(e, 90)), "max_error_deg": float(e.max()),
                "n_over_20_deg": int(np.sum(e > 20)), "median_time_s": float(np.median(times))}

    summary = {"n_frames": len(rows), "n_real": sum(r["image_id"].startswith("AS15") for r in rows),
               "coherence_min": float(min(r["coherence"] for r in rows)),
               "shading_axis": {"median_error_deg": float(np.median(np.abs(
                   [r["axis_error_deg"] for r in rows]))), "max_error_deg": float(np.max(np.abs(
                       [r["axis_error_deg"] for r in rows])))}}
    for name in VARIANTS:
        summary[name] = stats([r[name]["error_deg"] for r in rows],
                              [r[name]["time_s"] for r in rows])
        summary[name]["n_fell_back_to_12"] = sum(r[name]["n_tried"] > 2 for r in rows)
    summary["largest_change_deg"] = float(np.max(np.abs(
        [abs(r["axis"]["error_deg"]) - abs(r["12_azimuths"]["error_deg"]) for r in rows])))
    summary["time_ratio_axis_over_12"] = float(np.median(
        [r["axis"]["time_s"] / r["12_azimuths"]["time_s"] for r in rows]))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
