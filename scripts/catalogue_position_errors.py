"""Horizontal centre errors of the real crater catalogues, from their disagreement.

For every unified-catalogue crater with members from Head 2010, IAU 2015 and Salamuniccar 2011
(the three sources that overlap widely), the members' centres are put on the crater's tangent
plane (east, north, km) and divided by the diameter. The robust per-axis sigma of each pairwise
difference is ``s_ab^2 = s_a^2 + s_b^2`` for independent errors; the three pairs give each
source's own sigma (the "three-cornered hat"). The LROC 5-20 km craters overlap IAU and
Salamuniccar only: their sigma follows from each of those pairs with the sigma just found.

    python scripts/catalogue_position_errors.py [--out bench/results/catalogue_errors.json]

Reads only ``data/catalogue/unified.parquet`` (its ``members`` column).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def tangent_offsets(lat_deg, lon_deg, lat0_deg, lon0_deg, radius_km=1737.4):
    """East/north offsets (km) of points from a centre, small-angle tangent plane."""
    dlon = (np.asarray(lon_deg) - lon0_deg + 180.0) % 360.0 - 180.0
    e = np.radians(dlon) * np.cos(np.radians(lat0_deg)) * radius_km
    n = np.radians(np.asarray(lat_deg) - lat0_deg) * radius_km
    return np.stack([e, n], -1)


def robust_sigma(x):
    """Per-axis sigma from the median absolute deviation, pooled over the two axes."""
    x = np.asarray(x)
    return float(1.4826 * np.median(np.abs(x - np.median(x, axis=0))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "bench/results/catalogue_errors.json")
    a = ap.parse_args(argv)
    t = pq.read_table(REPO / "data/catalogue/unified.parquet",
                      columns=["diameter_km", "lat_deg", "lon_deg", "members"])
    D = t.column("diameter_km").to_numpy()
    lat0, lon0 = t.column("lat_deg").to_numpy(), t.column("lon_deg").to_numpy()
    pairs: dict[tuple[str, str], list] = {}
    trio = ("head2010", "iau2015", "salamuniccar")
    for k, mm in enumerate(t.column("members").to_pylist()):
        by = {m["source"]: m for m in mm}
        names = sorted(by)
        if len(names) < 2:
            continue
        off = {s: tangent_offsets(by[s]["lat_deg"], by[s]["lon_deg"], lat0[k], lon0[k]) / D[k]
               for s in names}
        common3 = all(s in by for s in trio)
        for i, s1 in enumerate(names):
            for s2 in names[i + 1:]:
                if (s1, s2) in {(x, y) for x in trio for y in trio} and not common3:
                    continue  # the trio's pairs on the same craters only
                pairs.setdefault((s1, s2), []).append(off[s1] - off[s2])
    sig = {f"{p[0]}-{p[1]}": {"n": len(v), "sigma_rel": robust_sigma(v)}
           for p, v in sorted(pairs.items()) if len(v) >= 30}
    s2 = {k: v["sigma_rel"] ** 2 for k, v in sig.items()}
    hi, hs, is_ = s2["head2010-iau2015"], s2["head2010-salamuniccar"], s2["iau2015-salamuniccar"]
    half = (hi + hs + is_) / 2
    own = {"head2010": half - is_, "iau2015": half - hs, "salamuniccar": half - hi}
    own = {k: float(np.sqrt(max(v, 0.0))) for k, v in own.items()}
    lroc = [np.sqrt(max(s2[f"{x}-lroc" if x < "lroc" else f"lroc-{x}"] - own[x] ** 2, 0.0))
            for x in ("iau2015", "salamuniccar") if (f"{x}-lroc" in s2 or f"lroc-{x}" in s2)]
    own["lroc"] = [float(v) for v in lroc]
    res = {"pairs": sig, "own_sigma_rel": own,
           "n_trio": int(sig["head2010-iau2015"]["n"])}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=1))
    for k, v in sig.items():
        print(f"{k:28s} n={v['n']:5d}  sigma of the difference {v['sigma_rel']:.4f} D")
    print("own per-axis sigma (x D):", json.dumps(own))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
