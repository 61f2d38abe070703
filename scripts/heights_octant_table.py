"""The seed's Table 2, measured: IDW heights from the catalogue vs LDEM_4, per octant.

Usage: ``python scripts/heights_octant_table.py [--n 100] [--radius 0.05] [--seed 0]``.
For ``--n`` random points per octant (uniform on the sphere within the seed's Kaguya limits
|lon| <= 174, |lat| <= 84), runs :func:`pipeline.science.heights_comparison.heights_comparison`
(sphere of ``--radius`` R, p chosen by leave-one-out) and prints per octant the medians of
P, RMS, H_N, H, delta, sigma and the RMS of delta (km). The numbers are in
``docs/catalogue-science.md``.
"""

from __future__ import annotations

import argparse

import numpy as np

from pipeline.catalogue.catalogue import load_catalogue
from pipeline.core.config import DEFAULT_DEM
from pipeline.core.errors import InputError
from pipeline.geometry.dem import open_dem
from pipeline.geometry.selenography import latlon_to_xyz, octant
from pipeline.science.heights_comparison import heights_comparison


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--radius", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cat = load_catalogue()
    dem = open_dem(DEFAULT_DEM)
    rng = np.random.default_rng(args.seed)
    print("| octant | points | no estimate | median n_ref | median P | median RMS | "
          "median H_N | median H | median delta | RMS delta | median sigma |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for o in range(1, 9):
        rows, skipped, tries = [], 0, 0
        while len(rows) + skipped < args.n and tries < 100 * args.n:
            tries += 1
            lat = float(np.degrees(np.arcsin(rng.uniform(-np.sin(np.radians(84)),
                                                         np.sin(np.radians(84))))))
            lon = float(rng.uniform(-174, 174))
            if octant(latlon_to_xyz(lat, lon)) != o:
                continue
            try:
                r = heights_comparison(lat, lon, cat, dem, radius_r=args.radius)
            except InputError:
                skipped += 1
                continue
            rows.append([r["n_ref"], r["P"], r["RMS_km"], r["H_N_km"], r["H_km"],
                         r["delta_km"], r["sigma_km"]])
        a = np.array(rows)
        med = np.median(a, axis=0)
        print(f"| {o} | {len(rows)} | {skipped} | {med[0]:.0f} | {med[1]:.2f} | {med[2]:.3f} | "
              f"{med[3]:.3f} | {med[4]:.3f} | {med[5]:.3f} | {np.sqrt(np.mean(a[:, 5] ** 2)):.3f}"
              f" | {med[6]:.3f} |")


if __name__ == "__main__":
    main()
