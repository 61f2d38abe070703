"""Benchmark of the image simulator: speed, and how well the truth describes the images.

    python bench/bench_render.py --out bench/results/render.json [--quick]

Measures, on one core (BLAS/OpenMP threads set to 1 unless the environment says otherwise):

* render time per stage of a nadir and an oblique view (1024 x 1024; 512 x 512 with --quick);
* the ray caster against its own baseline in the same run: the plain single-level march
  (``tile=0``) versus the two-level march with tile maxima (``tile=8``), same rays, same
  heightfield (the speed-up ratio, and the largest difference of the hit points);
* truth versus rendered rim: the rim locus seen in the ray-cast range image fitted with an
  ellipse against the truth ellipse (:func:`pipeline.simulate.simulate.rim_locus_offsets`), px;
* truth versus the picture: craters found by :func:`pipeline.detect.crater_detection.detect_craters`
  in the rendered image, matched to the visible truth craters, centre offsets in px.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")         # one core, as the issue asks

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.simulate import render  # noqa: E402
from pipeline.simulate import simulate as sim  # noqa: E402

SCENES = {
    "nadir_low_sun": sim.Scene(lat_deg=-22.0, lon_deg=15.5, alt_km=90.0, sun_elevation_deg=12.0,
                               sun_azimuth_deg=100.0, seed=1, image_id="bench-nadir"),
    "oblique_35deg": sim.Scene(lat_deg=-22.0, lon_deg=15.5, alt_km=90.0, off_nadir_deg=35.0,
                               look_azimuth_deg=45.0, sun_elevation_deg=25.0,
                               sun_azimuth_deg=120.0, seed=2, image_id="bench-oblique"),
}


def stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"n": 0}
    return {"n": int(v.size), "median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
            "max": float(v.max())}


def detector_offsets(r: sim.Rendering) -> dict:
    from pipeline.detect.crater_detection import DetectOptions, detect_craters, match_craters

    vis = [c for c in r.craters if c["visible"] and c["rim_visible_fraction"] > 0.9
           and 8.0 <= c["diameter_px"] <= 0.5 * r.image.shape[0]]
    if not vis:
        return {"n_truth": 0}
    sun = r.truth["sun"]
    det = detect_craters(r.image.astype(np.float32), sun_azimuth_deg=sun["image_azimuth_deg"],
                         sun_elevation_deg=max(sun["elevation_deg_at_target"], 2.0),
                         options=DetectOptions(min_diameter_px=8.0))
    tu = np.array([[c["ellipse_u_px"], c["ellipse_v_px"]] for c in vis])
    td = np.array([c["diameter_px"] for c in vis])
    pairs = match_craters(np.stack([det.u_px, det.v_px], -1), det.diameter_px, tu, td)
    if len(pairs) == 0:
        return {"n_truth": len(vis), "n_matched": 0}
    d = np.hypot(det.u_px[pairs[:, 0]] - tu[pairs[:, 1], 0],
                 det.v_px[pairs[:, 0]] - tu[pairs[:, 1], 1])
    rel = d / td[pairs[:, 1]]
    return {"n_truth": len(vis), "n_detected": len(det), "n_matched": int(len(pairs)),
            "centre_offset_px": stats(d), "centre_offset_over_diameter": stats(rel)}


def run(quick: bool) -> dict:
    size = 512 if quick else 1024
    cfg = sim.SimConfig(width=size, height=size, fov_deg=50.0)
    out = {"quick": quick, "image_px": [size, size], "python": platform.python_version(),
           "numpy": np.__version__, "scenes": {}}
    for name, scene in SCENES.items():
        captured = {}
        orig = render.cast_rays

        def spy(grid, h, o, d, _orig=orig, _cap=captured, **kw):
            if o.shape[0] >= size * size:
                _cap["args"] = (grid, h, o, d)
            return _orig(grid, h, o, d, **kw)

        sim.render.cast_rays = spy
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            r = sim.render_scene(scene, cfg)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        finally:
            sim.render.cast_rays = orig
        grid, h, o, d = captured["args"]
        rays = {}
        hits = {}
        for tile in (0, 8):
            c0 = time.process_time()
            hits[tile] = orig(grid, h, o, d, tile=tile)
            rays[f"tile_{tile}_cpu_s"] = round(time.process_time() - c0, 3)
        diff = np.hypot(hits[8][0] - hits[0][0], hits[8][1] - hits[0][1])
        rays["speedup_tile8_over_single_level"] = round(rays["tile_0_cpu_s"]
                                                        / rays["tile_8_cpu_s"], 3)
        rays["hit_difference_cells"] = {"p99": float(np.nanpercentile(diff, 99)),
                                        "max": float(np.nanmax(diff)),
                                        "over_2_cells": int(np.sum(diff > 2.0))}
        rim = sim.rim_locus_offsets(r, min_diameter_px=10.0)
        dist = [np.hypot(x["du_px"], x["dv_px"]) for x in rim]
        out["scenes"][name] = {
            "render_wall_s": round(wall, 3), "render_cpu_s": round(cpu, 3),
            "stages_cpu_s": r.timings_s, "grid_shape": r.truth["surface"]["grid_shape"],
            "gsd_km": r.truth["gsd_km"],
            "catalogue_craters_stamped": r.truth["surface"]["catalogue_craters_stamped"],
            "hidden_craters_stamped": r.truth["surface"]["hidden_craters_stamped"],
            "visible_truth_craters": int(sum(c["visible"] for c in r.craters)),
            "ray_cast": rays,
            "rim_locus_minus_truth_px": {"centre": stats(dist),
                                         "semi_major": stats([abs(x["da_px"]) for x in rim])},
            "detector_minus_truth": detector_offsets(r),
        }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(REPO / "bench" / "results" / "render.json"))
    p.add_argument("--quick", action="store_true", help="512 x 512 renders (< 60 s)")
    args = p.parse_args(argv)
    res = run(args.quick)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    for name, s in res["scenes"].items():
        print(f"{name}: render {s['render_wall_s']} s wall, ray cast speed-up "
              f"{s['ray_cast']['speedup_tile8_over_single_level']}x, rim-locus offset median "
              f"{s['rim_locus_minus_truth_px']['centre'].get('median', float('nan')):.3f} px, "
              f"detector offset median "
              f"{s['detector_minus_truth'].get('centre_offset_px', {}).get('median', 'n/a')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
