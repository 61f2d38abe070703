"""Do consecutive fixed frames line up on the ground? The orthos of the four real Apollo 15
frames, pair by pair.

Each of AS15-M-0295..0298 is run through resect with the 2 GSD sigma cap lifted (the cap
refuses 0295, 0296 and 0298 by 16-51 m, docs/real-frames.md; what is measured here is the
estimate, not the declaration). Each consecutive pair is orthorectified onto the first
frame's map grid (``pipeline.geometry.ortho``, LDEM_4 heights, cells of 176 m) with four poses in
turn: the crater fixes, the ISIS SPICE poses (0295/0296: 0297's extrapolated), the
WAC-registered references, and the sidecar priors. The shift of the second ortho against
the first in their overlap is measured by phase correlation of the band-passed images
(OpenCV ``phaseCorrelate``, 1-8 cell band, Hanning window), with its response (about 1 for
a clean peak, near 0 when there is none). The same Sun and 25 s apart: the shift is the two
poses' relative error on the ground. Also the time of one ortho (1354 x 1352 cells).

Writes ``--out`` (JSON) and ``docs/img/ortho_pair.png`` (the 0297/0298 overlap, red and
cyan, fix against SPICE).

    python bench/bench_ortho_pair.py --out bench/results/ortho_pair.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.cli.main import main as cli  # noqa: E402
from pipeline.core.config import DEFAULT_DEM  # noqa: E402
from pipeline.geometry.camera import Pose, camera_from_sidecar  # noqa: E402
from pipeline.geometry.dem import open_dem  # noqa: E402
from pipeline.geometry.ortho import map_grid_for, orthorectify, overlap_shift  # noqa: E402
from pipeline.io.imageio import read_image  # noqa: E402

FRAMES = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")
POSES = ("fix", "spice", "wac_reference", "prior")
CELL_M = 176.0


def _pose(iid: str, which: str, runs: Path) -> Pose:
    samples = ROOT / "sample_images"
    if which == "fix":
        doc = json.loads((runs / iid / "fix.json").read_text())
    elif which == "spice":
        doc = json.loads((samples / f"{iid}.truth.json").read_text())
    elif which == "wac_reference":
        doc = json.loads((samples / f"{iid}.wac_reference.json").read_text())
    else:
        doc = json.loads((samples / f"{iid}.json").read_text())["prior"]
    return Pose.from_center(np.array(doc["cam_from_world_rotation"], float),
                            np.array(doc["position_km"], float))


def _figure(pairs: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 4.8))
    axes = fig.subplots(1, 2)
    for ax, which in zip(axes, ("fix", "spice"), strict=True):
        a, b = pairs[which]
        both = np.isfinite(a) & np.isfinite(b)
        ys, xs = np.nonzero(both)
        cy, cx = int(np.median(ys)), int(np.median(xs))
        box = (slice(cy - 110, cy + 110), slice(cx - 110, cx + 110))

        def norm(x, box=box):
            v = x[box]
            lo, hi = np.nanpercentile(v, [1, 99])
            return np.clip(np.nan_to_num((v - lo) / (hi - lo)), 0, 1)

        ax.imshow(np.dstack([norm(a), norm(b), norm(b)]), interpolation="nearest")
        ax.set_title(f"{which}: 0297 red, 0298 cyan", fontsize=9)
        ax.set_axis_off()
    fig.suptitle("AS15-M-0297 and 0298 orthorectified onto one grid (176 m cells, 39 km "
                 "square): grey where they agree", fontsize=9)
    fig.savefig(path, dpi=110, bbox_inches="tight")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "ortho_pair.json"))
    ap.add_argument("--quick", action="store_true", help="the 0297/0298 pair only")
    ap.add_argument("--figure", default=None,
                    help="the overlap figure (default docs/img/ortho_pair.png; with --quick "
                         "beside --out)")
    args = ap.parse_args(argv)
    if args.figure is None:
        args.figure = (Path(args.out).with_suffix(".png") if args.quick
                       else ROOT / "docs" / "img" / "ortho_pair.png")
    frames = FRAMES[2:] if args.quick else FRAMES
    dem = open_dem(DEFAULT_DEM)
    res = {"cell_m": CELL_M, "frames": list(frames), "pairs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp)
        for iid in frames:
            assert cli(["run", str(ROOT / "sample_images" / f"{iid}.png"), "--out", str(runs),
                        "--to", "resect", "--no-report", "--quiet", "--set",
                        "resect.max_position_sigma_gsd=1000"]) == 0
        fig_pairs = {}
        times = []
        for first, second in zip(frames[:-1], frames[1:], strict=True):
            key = f"{first[-4:]}-{second[-4:]}"
            res["pairs"][key] = {}
            for which in POSES:
                out = []
                for iid in (first, second):
                    side = json.loads((ROOT / "sample_images" / f"{iid}.json").read_text())
                    cam = camera_from_sidecar(side["camera"])
                    img, _ = read_image(ROOT / "sample_images" / f"{iid}.png")
                    if iid == first:
                        grid = map_grid_for(cam, _pose(first, which, runs), cell_m=CELL_M)
                    t0 = time.perf_counter()
                    out.append(orthorectify(img.astype(np.float32), cam,
                                            _pose(iid, which, runs), grid,
                                            height_km=dem.height_km))
                    times.append(time.perf_counter() - t0)
                dx, dy, resp = overlap_shift(*out)
                res["pairs"][key][which] = {
                    "dx_cells": dx, "dy_cells": dy, "shift_km": float(np.hypot(dx, dy)) *
                    CELL_M / 1000.0, "response": resp}
                print(f"{key} {which:14s} shift {np.hypot(dx, dy):5.2f} cells "
                      f"({np.hypot(dx, dy) * CELL_M / 1000:.3f} km), response {resp:.2f}")
                if key == "0297-0298" and which in ("fix", "spice"):
                    fig_pairs[which] = out
        res["ortho_time_s_median"] = float(np.median(times))
        res["grid_shape"] = list(grid.shape)
    Path(args.out).write_text(json.dumps(res, indent=1))
    if len(fig_pairs) == 2:
        _figure(fig_pairs, Path(args.figure))
    print(f"one ortho: {res['ortho_time_s_median']:.2f} s median -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
