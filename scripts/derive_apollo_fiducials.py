"""Derive the nominal fiducial-mark layout of the Apollo 15 Metric SML scans.

The four mid-side fiducial marks of the 1012 x 1012 px `AS15-M-029[5-8]_SML.png` frames
(../shared/data/images/apollo15_metric/) are dark right triangles at the frame edges. Each
mark is segmented in each frame (dark component nearest the mid-side point, cleaned by a
morphological opening), its enclosing triangle fitted (cv2.minEnclosingTriangle), and the
per-vertex median over the frames is written, in focal-plane millimetres (x right, y down,
origin at the frame centre, scan pitch 0.005 mm x 22900 / 1012 per px), to
data/correct/apollo15_metric_fiducials.json. The calibration report's fiducial coordinates
are not in the project's data: this layout is measured, and the per-frame spread is recorded.

Usage: python scripts/derive_apollo_fiducials.py [--shared ../shared/data]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
FRAMES = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")
SIZE_PX = 1012
PITCH_MM = 0.005 * 22900 / SIZE_PX
NAMES = ("top", "left", "right", "bottom")
EXPECTED = {"top": (506, 8), "left": (8, 506), "right": (1004, 506), "bottom": (506, 1004)}


def mark_triangle(img: np.ndarray, where: tuple[float, float]) -> np.ndarray:
    """Enclosing triangle (3, 2) of the dark mark nearest ``where``, (u, v) px, sorted."""
    u, v = where
    half = 30
    c0, r0 = max(int(u) - half, 0), max(int(v) - half, 0)
    win = img[r0:int(v) + half, c0:int(u) + half]
    dark = (win <= 8).astype(np.uint8)
    dark = cv2.morphologyEx(dark, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, st, cen = cv2.connectedComponentsWithStats(dark, 8)
    ok = [j for j in range(1, n) if 60 <= st[j, 4] <= 400]
    j = min(ok, key=lambda j: np.hypot(cen[j, 0] + c0 - u, cen[j, 1] + r0 - v))
    ys, xs = np.nonzero(lab == j)
    # pixel corners of the component, in CONVENTIONS (u, v)
    pts = np.concatenate([np.c_[xs + dx, ys + dy] for dx in (0, 1) for dy in (0, 1)])
    pts = (pts + [c0, r0]).astype(np.float32)[:, None]
    _, tri = cv2.minEnclosingTriangle(pts)
    tri = tri.reshape(3, 2).astype(float)
    c = tri.mean(0)
    order = np.argsort(np.arctan2(tri[:, 1] - c[1], tri[:, 0] - c[0]))
    return tri[order]


def _centroid(p: np.ndarray) -> np.ndarray:
    from pipeline.correct.correction import polygon_centroid

    return polygon_centroid(p)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(REPO / ".." / "shared" / "data"))
    args = ap.parse_args()
    src = Path(args.shared) / "images" / "apollo15_metric"
    tris = {name: [] for name in NAMES}
    for frame in FRAMES:
        img = cv2.imread(str(src / f"{frame}_SML.png"), cv2.IMREAD_GRAYSCALE)
        for name in NAMES:
            tris[name].append(mark_triangle(img, EXPECTED[name]))
    meds = {}
    for name in NAMES:
        t = np.array(tris[name])
        # a shadow touching a mark in some frame only adds area: keep the frames whose
        # triangle is within 5 % of the smallest
        area = np.array([abs(cv2.contourArea(x.astype(np.float32))) for x in t])
        keep = area <= 1.05 * area.min()
        med = np.median(t[keep], axis=0)
        meds[name] = (med, float(np.max(np.abs(t[keep] - med))), keep)
    # second pass: centre each polygon on the marks as the template matcher of stage
    # `correct` measures them (median shift over the frames), so the nominal layout and the
    # measurements share one definition of a mark's position
    from pipeline.correct.correction import find_fiducials

    polys = [meds[name][0] for name in NAMES]
    shifts = []
    for frame in FRAMES:
        img = cv2.imread(str(src / f"{frame}_SML.png"), cv2.IMREAD_GRAYSCALE)
        meas, _ = find_fiducials(img.astype(np.float32), polys)
        shifts.append(meas - np.array([_centroid(p) for p in polys]))
    shift = np.nanmedian(np.array(shifts), axis=0)
    marks = []
    for k, name in enumerate(NAMES):
        med, spread, keep = meds[name]
        med = med + shift[k]
        mm = (med - SIZE_PX / 2.0) * PITCH_MM
        marks.append({"name": name, "polygon_mm": np.round(mm, 4).tolist(),
                      "point_mm": np.round((_centroid(med) - SIZE_PX / 2.0) * PITCH_MM,
                                           4).tolist(),
                      "frames_used": [f for f, k2 in zip(FRAMES, keep, strict=True) if k2],
                      "max_vertex_spread_px": round(spread, 3),
                      "template_shift_px": np.round(shift[k], 3).tolist()})
    doc = {"camera": "Apollo 15 Metric (mapping) camera, SML scans 1012 px",
           "frame": "focal plane mm, x right, y down, origin at the frame centre",
           "scan_pitch_mm": PITCH_MM, "scan_size_px": SIZE_PX,
           "source_frames": list(FRAMES), "marks": marks,
           "derived_by": "scripts/derive_apollo_fiducials.py"}
    out = REPO / "data" / "correct" / "apollo15_metric_fiducials.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
