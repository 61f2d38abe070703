"""Benchmark of the camera models: undistortion, ray-surface intersection, real-data accuracy.

Usage::

    python bench/bench_cameras.py --out bench/results/cameras.json [--quick]

Cases (each against a baseline in the same run; ratios are baseline time / ours):

* ``unproject``: :meth:`FrameCamera.unproject` (Newton, to 1e-14) vs ``cv2.undistortPoints``
  (OpenCV's fixed-point iteration, 200 iterations / 1e-14) on the same strongly distorted
  camera; reports points per second and the worst round-trip error of each (px).
* ``apollo_unproject``: :class:`ApolloMetricCamera` round trip (pixels -> rays -> pixels).
* ``intersect_dem``: :func:`intersect_dem` on LOLA LDEM_4 (data/dem) for the AS15-M-0297
  full frame rays vs :func:`intersect_sphere` (the lower bound of any surface intersection);
  reports rays per second and the largest ``|h(X) - (|X| - R)|`` (km).
* ``control_network``: reprojection RMS of the ISIS Apollo control network (data/isis) with
  the ISD cameras, per image, a priori and after a 3-angle pointing fit (Sub4 pixels); and
  the RMS after triangulating each point from its own measures (the camera model's
  consistency, independent of the network's ground coordinates).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.core.config import DEFAULT_DEM  # noqa: E402
from pipeline.geometry.camera import (  # noqa: E402
    FrameCamera,
    Pose,
    intersect_dem,
    intersect_sphere,
    project_world,
    rays_world,
)
from pipeline.io.isis import geometry_from_isd, read_cube_geometry  # noqa: E402


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_unproject(n: int, repeat: int) -> dict:
    cam = FrameCamera(1000, 800, 900.0, 910.0, 500.3, 400.2, k1=-0.21, k2=0.06, k3=-0.01,
                      p1=1.2e-3, p2=-2.1e-3)
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [1000, 800], (n, 2))
    K, dist = cam.to_opencv()
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    t_ours = _best(lambda: cam.unproject(uv), repeat)
    t_cv = _best(lambda: cv2.undistortPoints((uv - 0.5).reshape(-1, 1, 2), K, dist,
                                             criteria=crit), repeat)
    rays = cam.unproject(uv)
    err_ours = float(np.max(np.abs(cam.project(rays) - uv)))
    xy = cv2.undistortPoints((uv - 0.5).reshape(-1, 1, 2), K, dist, criteria=crit)[:, 0]
    err_cv = float(np.max(np.abs(cam.project(np.c_[xy, np.ones(n)]) - uv)))
    return {"n_points": n, "ours_points_per_s": n / t_ours, "cv2_points_per_s": n / t_cv,
            "speed_ratio_cv2_over_ours": t_cv / t_ours, "ours_max_roundtrip_px": err_ours,
            "cv2_max_roundtrip_px": err_cv}


def bench_apollo(n: int, repeat: int) -> dict:
    geo = read_cube_geometry(REPO / "data" / "isis" / "AS15-M-0297_crop.cub")
    cam = geo.camera(width=1012, height=1012)
    uv = np.random.default_rng(1).uniform(0, 1012, (n, 2))
    t = _best(lambda: cam.project(cam.unproject(uv)), repeat)
    err = float(np.max(np.abs(cam.project(cam.unproject(uv)) - uv)))
    return {"n_points": n, "roundtrip_points_per_s": n / t, "max_roundtrip_px": err}


def bench_intersect(n_side: int, repeat: int) -> dict:
    from pipeline.geometry.dem import open_dem

    dem = open_dem(DEFAULT_DEM)
    geo = read_cube_geometry(REPO / "data" / "isis" / "AS15-M-0297_crop.cub")
    cam = geo.camera(width=1012, height=1012)
    g = np.linspace(0, 1012, n_side)
    uv = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    o, d = rays_world(cam, geo.pose, uv)
    t_dem = _best(lambda: intersect_dem(o, d, dem), repeat)
    t_sph = _best(lambda: intersect_sphere(o, d), repeat)
    X = intersect_dem(o, d, dem)
    from pipeline.geometry.selenography import xyz_to_latlon

    lat, lon, h = xyz_to_latlon(X)
    Xs = intersect_sphere(o, d)
    return {"n_rays": len(uv), "dem_rays_per_s": len(uv) / t_dem,
            "sphere_rays_per_s": len(uv) / t_sph, "time_ratio_dem_over_sphere": t_dem / t_sph,
            "max_height_residual_km": float(np.max(np.abs(dem.height_km(lat, lon) - h))),
            "max_dem_vs_sphere_shift_km": float(np.max(np.linalg.norm(X - Xs, axis=1)))}


def bench_network() -> dict:
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    net = REPO / "data" / "isis" / "apollo_network"
    images = json.loads((net / "images.json").read_text())
    rows = list(csv.DictReader(open(net / "measures.csv")))
    out: dict = {}
    cams = {}
    for name, info in images.items():
        label = {"IsisCube": {"AlphaCube": info["alpha_cube"],
                              "Instrument": {"StartTime": info["start_time"]}}}
        geo = geometry_from_isd(json.loads((net / name).read_text()), label=label)
        cam, pose = geo.camera(), geo.pose
        sel = [r for r in rows if r["serial"] == info["serial"]]
        uv = np.array([(float(r["sample"]) - 0.5, float(r["line"]) - 0.5) for r in sel])
        X = np.array([(float(r["x_km"]), float(r["y_km"]), float(r["z_km"])) for r in sel])

        def res(w, cam=cam, pose=pose, X=X, uv=uv):
            R = Rotation.from_rotvec(w).as_matrix() @ pose.R
            return (project_world(cam, Pose.from_center(R, pose.center_km), X)[0] - uv).ravel()

        r0 = res(np.zeros(3)).reshape(-1, 2)
        sol = least_squares(res, np.zeros(3))
        r1 = sol.fun.reshape(-1, 2)
        out.setdefault("per_image", {})[name] = {"n_measures": len(uv),
                     "rms_apriori_px": float(np.sqrt(np.mean(np.sum(r0**2, axis=1)))),
                     "mean_apriori_px": r0.mean(axis=0).round(2).tolist(),
                     "rms_after_pointing_fit_px": float(np.sqrt(np.mean(np.sum(r1**2, 1)))),
                     "pointing_correction_deg": float(np.degrees(np.linalg.norm(sol.x)))}
        cams[info["serial"]] = (cam, pose)
    # triangulate every point from its measures (no use of the network's ground points)
    points = {}
    for r in rows:
        points.setdefault(r["point_id"], []).append(r)
    res, shift = [], []
    for ms in points.values():
        A, b, obs = np.zeros((3, 3)), np.zeros(3), []
        for m in ms:
            cam, pose = cams[m["serial"]]
            uv = np.array([[float(m["sample"]) - 0.5, float(m["line"]) - 0.5]])
            o, d = rays_world(cam, pose, uv)
            P = np.eye(3) - np.outer(d[0], d[0])
            A += P
            b += P @ o[0]
            obs.append((cam, pose, uv[0]))
        X = np.linalg.solve(A, b)
        shift.append(np.linalg.norm(X - [float(ms[0][k]) for k in ("x_km", "y_km", "z_km")]))
        res.extend(project_world(c, p, X[None])[0][0] - uv for c, p, uv in obs)
    res = np.array(res)
    out["triangulation"] = {"n_measures": len(res),
                            "reprojection_rms_px": float(np.sqrt(np.mean(np.sum(res**2, 1)))),
                            "median_shift_from_network_ground_km": float(np.median(shift))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "cameras.json")
    ap.add_argument("--quick", action="store_true", help="small sizes (< 60 s)")
    args = ap.parse_args(argv)
    n, repeat, side = (20_000, 3, 64) if args.quick else (500_000, 5, 256)
    t0 = time.perf_counter()
    result = {
        "benchmark": "cameras", "quick": args.quick,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "numpy": np.__version__, "opencv": cv2.__version__},
        "unproject": bench_unproject(n, repeat),
        "apollo_unproject": bench_apollo(n, repeat),
        "intersect_dem": bench_intersect(side, repeat),
        "control_network": bench_network(),
    }
    result["wall_s"] = time.perf_counter() - t0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
