"""``selenofix catalogue select``: print the craters in a sphere or cube around a point."""

from __future__ import annotations

import csv
import json
import math
import sys

from pipeline.cli.commands._radius import add_radius_arguments, radius_km
from pipeline.core.errors import InputError

#: Printed columns (``members`` is nested and left out; those a catalogue lacks are skipped),
#: then the distance from the centre.
COLUMNS = ("id", "name", "source", "source_id", "n_sources", "lat_deg", "lon_deg",
           "diameter_km", "depth_km", "h_km", "radius_km", "x_km", "y_km", "z_km",
           "xi", "eta", "zeta", "octant", "shift_east_km", "shift_north_km")


def register(add) -> None:
    """Add ``catalogue select`` to the command line."""
    p = add(("catalogue", "select"), help="print the catalogue craters inside a sphere or an "
            "ME-axis-aligned cube around a latitude/longitude")
    p.add_argument("--lat", type=float, required=True, help="centre latitude, deg")
    p.add_argument("--lon", type=float, required=True, help="centre east longitude, deg")
    add_radius_arguments(p, required=True)
    p.add_argument("--shape", choices=("sphere", "cube"), default="sphere")
    p.add_argument("--height-km", type=float, default=0.0,
                   help="height of the centre above the Moon's sphere, km (default 0)")
    p.add_argument("--min-diameter-km", type=float, default=0.0)
    p.add_argument("--format", choices=("csv", "json"), default="csv")
    p.add_argument("--catalogue", default=None, metavar="FILE",
                   help="catalogue Parquet file (default: data/catalogue/unified.parquet)")
    p.set_defaults(func=main)


def _clean(v):
    """JSON-safe Python value (NaN -> None, numpy scalars -> Python)."""
    import numpy as np

    if isinstance(v, np.float32):
        v = float(str(v))  # shortest decimal that round-trips in float32
    elif isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def main(args) -> int:
    """Select and print; return 0."""
    import numpy as np

    from pipeline.catalogue.catalogue import load_catalogue
    from pipeline.core.config import R_MOON_KM

    if abs(args.lat) > 90 or not math.isfinite(args.lat) or not math.isfinite(args.lon):
        raise InputError(None, f"--lat must be in [-90, 90] and --lon finite, got "
                         f"{args.lat}, {args.lon}")
    if not args.radius >= 0:
        raise InputError(None, f"--radius must be >= 0, got {args.radius}")
    cat = load_catalogue(args.catalogue)
    r_km = radius_km(args.radius, args.unit)
    idx = cat.select(args.lat, args.lon, r_km, shape=args.shape, unit="km",
                     h_km=args.height_km)
    if args.min_diameter_km > 0:
        idx = idx[cat.column("diameter_km")[idx] >= args.min_diameter_km]
    phi, lam = math.radians(args.lat), math.radians(args.lon)
    r = R_MOON_KM + args.height_km
    centre = np.array([r * math.cos(phi) * math.cos(lam), r * math.cos(phi) * math.sin(lam),
                       r * math.sin(phi)])
    dist = np.linalg.norm(cat.xyz_km[idx] - centre, axis=1)
    cols = [c for c in COLUMNS if c in cat.table.column_names]
    rows = [[_clean(cat.column(c)[i]) for c in cols] + [round(float(d), 4)]
            for i, d in zip(idx, dist, strict=True)]
    header = cols + ["distance_km"]
    if args.format == "json":
        query = {"lat_deg": args.lat, "lon_deg": args.lon, "radius": args.radius,
                 "unit": args.unit, "radius_km": r_km, "shape": args.shape,
                 "height_km": args.height_km,
                 "min_diameter_km": args.min_diameter_km, "frame": "MOON_ME",
                 "catalogue": str(cat.path)}
        json.dump({"query": query, "count": len(rows),
                   "rows": [dict(zip(header, r, strict=True)) for r in rows]},
                  sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        w = csv.writer(sys.stdout, lineterminator="\n")
        w.writerow(header)
        w.writerows(["" if v is None else v for v in r] for r in rows)
    if not rows:
        print(f"note: no catalogue crater within {r_km:g} km ({args.shape}; --radius is in "
              f"--unit {args.unit})", file=sys.stderr)
    return 0
