"""Benchmark: catalogue cube/sphere selection through the cKDTree vs a brute-force numpy scan.

Usage::

    python bench/bench_catalogue.py --out bench/results/catalogue.json [--quick]

On the shipped catalogue (``data/catalogue/unified.parquet``) and on a synthetic one of
2,000,000 craters uniform on the sphere (heights uniform in -5..5 km, seeded), for each shape
(sphere, cube) and radius (0.01, 0.05, 0.1 R), the same random centres (uniform on the
sphere, seeded) are answered by :meth:`pipeline.catalogue.catalogue.Catalogue.select` and by a scan
of every centre (``|d|^2 <= r^2`` / ``max|d_i| <= r`` over the whole array, then
``flatnonzero``); both answers are checked to be identical. Reported per case: the median
time per query of each, the speed-up ratio (scan / tree), the median number selected.
Also the tree build time and one footprint query (``within_footprint``) per catalogue.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.catalogue.catalogue import Catalogue, load_catalogue  # noqa: E402
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz  # noqa: E402

RADII_R = (0.01, 0.05, 0.1)


def uniform_sphere(n: int, rng: np.random.Generator):
    """Latitudes and longitudes (deg) of n points uniform on the sphere."""
    return np.degrees(np.arcsin(rng.uniform(-1, 1, n))), rng.uniform(-180, 180, n)


def scan(cols, centre: np.ndarray, r_km: float, shape: str) -> np.ndarray:
    """The brute-force baseline: test every centre (x, y, z as contiguous columns)."""
    dx, dy, dz = (c - v for c, v in zip(cols, centre, strict=True))
    if shape == "cube":
        return np.flatnonzero((np.abs(dx) <= r_km) & (np.abs(dy) <= r_km) & (np.abs(dz) <= r_km))
    return np.flatnonzero(dx * dx + dy * dy + dz * dz <= r_km * r_km)


def median_us(times) -> float:
    return float(np.median(times) * 1e6)


def bench_one(name: str, cat: Catalogue, n_queries: int, n_scan: int, seed: int) -> list[dict]:
    """All shape/radius cases on one catalogue."""
    t0 = time.perf_counter()
    cat._tree = None
    cat.tree  # noqa: B018  (build it, timed)
    build_s = time.perf_counter() - t0
    cols = [np.ascontiguousarray(cat.xyz_km[:, k]) for k in range(3)]
    rng = np.random.default_rng(seed)
    lat, lon = uniform_sphere(n_queries, rng)
    out = []
    for shape in ("sphere", "cube"):
        for r in RADII_R:
            t_tree, t_scan, n_sel = [], [], []
            for i in range(n_queries):
                a = time.perf_counter()
                idx = cat.select(lat[i], lon[i], r, shape=shape)
                t_tree.append(time.perf_counter() - a)
                n_sel.append(idx.size)
                if i < n_scan:
                    c = latlon_to_xyz(lat[i], lon[i])
                    a = time.perf_counter()
                    ref = scan(cols, c, r * R_MOON_KM, shape)
                    t_scan.append(time.perf_counter() - a)
                    if not np.array_equal(idx, ref):
                        raise AssertionError(f"{name} {shape} r={r}: tree and scan differ")
            row = {"catalogue": name, "n": len(cat), "shape": shape, "radius_R": r,
                   "n_queries": n_queries, "n_scan_queries": n_scan,
                   "median_selected": float(np.median(n_sel)),
                   "tree_median_us": round(median_us(t_tree), 2),
                   "scan_median_us": round(median_us(t_scan), 2),
                   "speedup": round(median_us(t_scan) / median_us(t_tree), 1),
                   "tree_build_s": round(build_s, 3)}
            print(f"{name:10s} n={len(cat):8d} {shape:6s} r={r:5.2f} R"
                  f"  sel~{row['median_selected']:8.0f}"
                  f"  tree {row['tree_median_us']:9.1f} us  scan {row['scan_median_us']:10.1f} us"
                  f"  x{row['speedup']}", flush=True)
            out.append(row)
    # one footprint (a 200 x 200 km box centred on random points), timed vs a convex scan
    t_fp, t_fs = [], []
    for i in range(min(n_scan, 20)):
        la, lo = float(np.clip(lat[i], -80, 80)), float(lon[i])
        d = 100.0 / R_MOON_KM * 180 / np.pi
        poly = np.array([(la - d, lo - d), (la - d, lo + d), (la + d, lo + d), (la + d, lo - d)])
        a = time.perf_counter()
        got = cat.within_footprint(poly)
        t_fp.append(time.perf_counter() - a)
        v = latlon_to_xyz(poly[:, 0], poly[:, 1], radius_km=1.0)
        a = time.perf_counter()
        s = cat.xyz_km @ np.cross(v, np.roll(v, -1, axis=0)).T
        ref = np.flatnonzero((cat.xyz_km @ v.sum(0) > 0) & (np.all(s > 0, 1) | np.all(s < 0, 1)))
        t_fs.append(time.perf_counter() - a)
        if not np.array_equal(got, ref):
            raise AssertionError(f"{name} footprint: tree and scan differ")
    out.append({"catalogue": name, "n": len(cat), "shape": "footprint_200km",
                "n_queries": len(t_fp), "tree_median_us": round(median_us(t_fp), 2),
                "scan_median_us": round(median_us(t_fs), 2),
                "speedup": round(median_us(t_fs) / median_us(t_fp), 1)})
    print(f"{name:10s} footprint 200 km: tree {median_us(t_fp):.0f} us, "
          f"scan {median_us(t_fs):.0f} us", flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="bench/results/catalogue.json")
    p.add_argument("--quick", action="store_true", help="fewer queries (< 60 s)")
    p.add_argument("--n-synthetic", type=int, default=2_000_000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    nq, ns = (100, 10) if args.quick else (2000, 100)
    t_start = time.perf_counter()
    results = bench_one("unified", load_catalogue(), nq, ns * 5, args.seed)
    rng = np.random.default_rng(args.seed + 1)
    lat, lon = uniform_sphere(args.n_synthetic, rng)
    h = rng.uniform(-5, 5, args.n_synthetic)
    synth = Catalogue.from_arrays(lat, lon, np.full(args.n_synthetic, 1.0), h_km=h)
    results += bench_one(f"synthetic_{args.n_synthetic // 1_000_000}M"
                         if args.n_synthetic >= 1_000_000 else "synthetic", synth, nq, ns,
                         args.seed + 2)
    record = {
        "bench": "catalogue", "quick": args.quick, "seed": args.seed,
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpu_count": os.cpu_count(), "numpy": np.__version__,
                    "scipy": scipy.__version__},
        "baseline": "brute-force numpy scan over all centres, same queries, same run",
        "wall_s": round(time.perf_counter() - t_start, 1),
        "results": results,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {out} ({record['wall_s']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
