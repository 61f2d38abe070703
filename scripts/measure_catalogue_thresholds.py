"""Measure the distributions that set the catalogue cross-match thresholds (docs/catalogue.md).

Usage::

    python scripts/measure_catalogue_thresholds.py [--shared ../shared/data]

For every pair of entries from *different* source catalogues closer than one mean diameter,
it computes ``x = centre distance / mean diameter`` and ``q = max(D) / min(D)``, then prints

1. the density of pairs per unit area of the ``x`` disc (counts / (x_hi^2 - x_lo^2)),
   normalised to its level at 0.8 < x < 1 (random neighbours give a flat density 1; true
   duplicates a peak at small x), for pairs with q <= 1.5;
2. the histogram of q for close pairs (x < 0.15) beside the one of random pairs
   (0.5 < x < 1, scaled to the same area);
3. how many entries merge for a few (k, ratio) choices;
4. from the shipped catalogue's members: the systematic rotation between each source and
   the representatives it was merged with (weights 1/D^2, 50 bootstrap resamples for the
   standard deviation): measured, not applied.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scipy.spatial.transform import Rotation  # noqa: E402

from pipeline.catalogue import build as cb  # noqa: E402
from pipeline.catalogue.catalogue import load_catalogue  # noqa: E402
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz  # noqa: E402


def main(argv=None) -> int:
    """Print the measurements; return 0."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shared", default="../shared/data")
    args = p.parse_args(argv)
    paths = cb.find_sources(Path(args.shared) / "catalogues")
    parts = {k: cb.read_source(v, cb.SOURCE_SPECS[k]) for k, v in paths.items()}
    lat = np.concatenate([t["lat_deg"] for t in parts.values()])
    lon = np.concatenate([t["lon_deg"] for t in parts.values()])
    dia = np.concatenate([t["diameter_km"] for t in parts.values()])
    src = np.concatenate([[k] * t["lat_deg"].size for k, t in parts.items()])
    u = latlon_to_xyz(lat, lon, radius_km=1.0)
    neigh = cKDTree(u).query_ball_point(u, 2 * np.sin(dia / R_MOON_KM / 2))
    ii = np.repeat(np.arange(lat.size), [len(x) for x in neigh])
    jj = np.concatenate([np.asarray(x, dtype=int) for x in neigh])
    keep = (ii < jj) & (src[ii] != src[jj])
    ii, jj = ii[keep], jj[keep]
    dist = R_MOON_KM * np.arccos(np.clip(np.sum(u[ii] * u[jj], 1), -1, 1))
    x = dist / (0.5 * (dia[ii] + dia[jj]))
    q = np.maximum(dia[ii], dia[jj]) / np.minimum(dia[ii], dia[jj])
    edges = np.round(np.arange(0, 1.0001, 0.05), 3)
    area = edges[1:] ** 2 - edges[:-1] ** 2
    h = np.histogram(x[q <= 1.5], bins=edges)[0]
    dens = h / area
    dens /= dens[-4:].mean()
    print("1. pair density per unit area vs x = d / Dmean (q <= 1.5), 1 = random neighbours")
    for lo, hi, n, d in zip(edges[:-1], edges[1:], h, dens, strict=True):
        print(f"   x {lo:4.2f}-{hi:4.2f}  pairs {n:6d}  density {d:8.1f}")
    qe = [1, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.8, 2, 3, 5, 1e9]
    near = np.histogram(q[x < 0.15], bins=qe)[0]
    rand = np.histogram(q[(x > 0.5) & (x < 1)], bins=qe)[0] * 0.15**2 / (1 - 0.5**2)
    print("2. diameter ratio q: close pairs (x < 0.15) vs random pairs scaled to that area")
    for lo, hi, a, b in zip(qe[:-1], qe[1:], near, rand, strict=True):
        print(f"   q {lo:4.1f}-{hi:<6.3g} close {a:6d}  random {b:8.1f}")
    print("3. entries merged (of", lat.size, ") for thresholds k (x <) and ratio (q <=)")
    for k in (0.15, 0.2, 0.25, 0.3, 0.35):
        row = []
        for ratio in (1.3, 1.5, 1.7):
            lab = cb.cross_match(lat, lon, dia, src, k=k, max_diameter_ratio=ratio)
            row.append(f"ratio {ratio}: {lat.size - lab.max() - 1:6d}")
        print(f"   k {k:4.2f}  " + "  ".join(row))
    systematic_rotations()
    return 0


def systematic_rotations(n_boot: int = 50, seed: int = 0) -> None:
    """Print section 4: rotation (arcsec, ME axes) taking each source onto its references."""
    cat = load_catalogue()
    mt = cat.members_table()
    row = mt.column("row").to_numpy()
    src = mt.column("source").to_numpy(zero_copy_only=False)
    rep = cat["source"][row]
    a_all = latlon_to_xyz(mt.column("lat_deg").to_numpy().astype(float),
                          mt.column("lon_deg").to_numpy().astype(float), radius_km=1.0)
    b_all = latlon_to_xyz(cat["lat_deg"][row], cat["lon_deg"][row], radius_km=1.0)
    w_all = 1.0 / np.maximum(cat["diameter_km"][row], 1.0) ** 2
    rng = np.random.default_rng(seed)
    arcsec = 180 / np.pi * 3600
    print("4. rotation vector (arcsec about ME x, y, z) taking a source onto the kept positions")
    for ref in ("head2010", "lroc", "wang2022"):
        for s in ("head2010", "lroc", "salamuniccar", "iau2015"):
            k = (src == s) & (rep == ref)
            if s == ref or k.sum() < 30:
                continue
            a, b, w = a_all[k], b_all[k], w_all[k]
            rv = Rotation.align_vectors(b, a, weights=w)[0].as_rotvec() * arcsec
            boot = []
            for _ in range(n_boot):
                i = rng.integers(0, a.shape[0], a.shape[0])
                boot.append(Rotation.align_vectors(b[i], a[i], weights=w[i])[0].as_rotvec())
            sd = np.std(boot, axis=0) * arcsec
            print(f"   {s:12s} -> {ref:9s} n={k.sum():5d}  {np.round(rv, 1)} +- {np.round(sd, 1)}"
                  f"  ({np.linalg.norm(rv) / arcsec * R_MOON_KM * 1e3:.0f} m at the surface)")


if __name__ == "__main__":
    sys.exit(main())
