"""Zoomed views of real-frame craters: detected rims (green) and SPICE projections (red).

The visual check behind "Centre bias under a low Sun" in docs/detect.md: runs ``correct`` +
``detect`` on an Apollo frame of ``sample_images/`` and draws, for the first matched
catalogue craters of 25-70 px, the raw frame at 6x beside the same with both circles.

Usage::

    python bench/plot_detect_offsets.py AS15-M-0297 --out bench/results/tmp/offsets.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_detect import real_truth, run_pipeline  # noqa: E402

from pipeline.detect.crater_detection import match_craters  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("image_id", nargs="?", default="AS15-M-0297")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "tmp" / "offsets.png"))
    ap.add_argument("--n", type=int, default=4, help="craters shown")
    args = ap.parse_args(argv)
    image = REPO / "sample_images" / f"{args.image_id}.png"
    _, uv, d, _, _ = run_pipeline(image, REPO / "bench" / "results" / "tmp" / "detect" / "runs")
    t_uv, t_d, _ = real_truth(args.image_id)
    img = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
    zoom, tiles = 6, []
    for a, b in match_craters(uv, d, t_uv, t_d):
        if not 25 < t_d[b] < 70 or len(tiles) >= args.n:
            continue
        half = int(0.8 * t_d[b]) + 4
        u0, v0 = int(t_uv[b, 0]) - half, int(t_uv[b, 1]) - half
        crop = img[max(v0, 0):v0 + 2 * half, max(u0, 0):u0 + 2 * half]
        if crop.shape != (2 * half, 2 * half):
            continue
        big = cv2.cvtColor(cv2.resize(crop, None, fx=zoom, fy=zoom,
                                      interpolation=cv2.INTER_CUBIC), cv2.COLOR_GRAY2BGR)
        drawn = big.copy()
        for (cu, cv_), dd, col in ((t_uv[b], t_d[b], (0, 0, 255)), (uv[a], d[a], (0, 255, 0))):
            # pixel centres at +0.5 (CONVENTIONS): (u - u0) * zoom in the zoomed crop
            cx, cy = (cu - u0) * zoom, (cv_ - v0) * zoom
            cv2.circle(drawn, (int(cx * 16), int(cy * 16)), int(dd / 2 * zoom * 16), col, 1,
                       cv2.LINE_AA, shift=4)
            cv2.drawMarker(drawn, (int(cx), int(cy)), col, cv2.MARKER_CROSS, 8)
        tiles.append(cv2.resize(np.hstack([big, drawn]), (800, 400)))
    if not tiles:
        print("no matched crater of 25-70 px")
        return 1
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.vstack(tiles))
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
