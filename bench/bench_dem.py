"""Benchmark of DEM sampling: ``Dem.height_km`` against scipy's RegularGridInterpolator.

Usage::

    python bench/bench_dem.py --out bench/results/dem.json [--quick]

Both sample the project's LDEM_4 (data/dem) bilinearly at the same random points (uniform on
the sphere, longitudes 0..360); the baseline is ``scipy.interpolate.RegularGridInterpolator``
on the grid padded by one wrapped column on each side and the polar rows (the usual way to
wrap a global grid for scipy). The result records points per second of each, the speed ratio
and the largest difference between them (km; they compute the same bilinear function).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import RegularGridInterpolator

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.core.config import DEFAULT_DEM  # noqa: E402
from pipeline.geometry.dem import open_dem  # noqa: E402
from pipeline.geometry.selenography import latlon_to_xyz, xyz_to_latlon  # noqa: E402


def scipy_baseline(dem):
    """A RegularGridInterpolator over the DEM's grid, padded to wrap in longitude."""
    lat, lon, z = dem.grid()
    lat, z = lat[::-1], z[::-1]  # ascending latitude
    lon_p = np.concatenate([[lon[-1] - 360.0], lon, [lon[0] + 360.0]])
    z_p = np.concatenate([z[:, -1:], z, z[:, :1]], axis=1)
    lat_p = np.concatenate([[-90.0], lat, [90.0]])
    z_p = np.concatenate([z_p[:1], z_p, z_p[-1:]], axis=0)
    rgi = RegularGridInterpolator((lat_p, lon_p), z_p, method="linear")

    def sample(qlat, qlon):
        qlon = np.mod(qlon + 180.0, 360.0) - 180.0
        return rgi(np.column_stack([qlat, qlon]))

    return sample


def _best_time(fn, *args, repeats):
    best = np.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def _round_trip(lat, lon, h):
    return xyz_to_latlon(latlon_to_xyz(lat, lon, h))


def main(argv=None) -> int:
    """Run the benchmark and write its JSON; return the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="small sizes (< 60 s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    sizes = [10_000, 100_000, 1_000_000] if args.quick else [10_000, 1_000_000, 10_000_000]
    repeats = 3 if args.quick else 5
    t0 = time.perf_counter()
    dem = open_dem(DEFAULT_DEM)
    t_open = time.perf_counter() - t0
    baseline = scipy_baseline(dem)
    rng = np.random.default_rng(args.seed)
    rows = []
    for n in sizes:
        lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
        lon = rng.uniform(0, 360, n)
        t_ours, h_ours = _best_time(dem.height_km, lat, lon, repeats=repeats)
        t_base, h_base = _best_time(baseline, lat, lon, repeats=repeats)
        t_xyz, _ = _best_time(_round_trip, lat, lon, h_ours, repeats=repeats)
        rows.append({
            "n_points": n,
            "dem_height_km_s": t_ours,
            "scipy_rgi_s": t_base,
            "speedup_vs_scipy": t_base / t_ours,
            "max_abs_diff_km": float(np.max(np.abs(h_ours - h_base))),
            "latlon_xyz_round_trip_s": t_xyz,
        })
        print(f"n={n:>9}: Dem.height_km {t_ours:.4f} s, scipy RGI {t_base:.4f} s, "
              f"x{t_base / t_ours:.1f}, max diff {rows[-1]['max_abs_diff_km']:.2e} km")
    result = {
        "benchmark": "dem",
        "dem": "data/dem/LDEM_4.LBL",
        "dem_digest": dem.digest,
        "open_dem_s": t_open,
        "quick": args.quick,
        "seed": args.seed,
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "machine": platform.machine()},
        "results": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
