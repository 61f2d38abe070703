"""``selenofix heights --lat --lon``: the seed's HeightsComparison for one point (eq. 10-12).

Selects the catalogue objects in a sphere or an ME-axis-aligned cube of radius r (``--radius``
in km, or in ``--unit R``; by default the seed's r = 0.05 R) around the point, interpolates
their heights to the point by inverse distance weighting with the power p chosen by
leave-one-out RMS (or given), compares with the DEM height there and prints the seed's Table 2
columns: P (the power), RMS (leave-one-out), H_N (the catalogue estimate), H (the DEM),
delta = H - H_N and sigma (the weighted spread of the reference heights).
``--out`` writes the selection as CSV.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.cli.commands._paths import output_file
from pipeline.cli.commands._radius import add_radius_arguments, radius_km
from pipeline.core.errors import InputError

if TYPE_CHECKING:
    import numpy as np

#: The selection radius when ``--radius`` is not given: the seed's r = 0.05 R.
DEFAULT_RADIUS_R = 0.05


def register(add) -> None:
    """Add ``heights`` to the command line."""
    p = add(("heights",), help="IDW height of a point from the catalogue objects around it, "
            "compared with the DEM (the seed's HeightsComparison)")
    p.add_argument("--lat", type=float, required=True, help="latitude, deg (planetocentric)")
    p.add_argument("--lon", type=float, required=True, help="east longitude, deg")
    add_radius_arguments(p, required=False,
                         default_text=f"; default the seed's {DEFAULT_RADIUS_R} R")
    p.add_argument("--shape", choices=("sphere", "cube"), default="sphere")
    p.add_argument("--p", dest="power", default="auto",
                   help="IDW power, or 'auto' to choose it by leave-one-out RMS (default)")
    p.add_argument("--p-grid", default="0.5:6:0.25",
                   help="powers tried by --p auto, START:STOP:STEP (default %(default)s)")
    p.add_argument("--dem", default=None, metavar="FILE",
                   help="DEM for H (default data/dem/LDEM_4.LBL)")
    p.add_argument("--catalogue", default=None, metavar="FILE",
                   help="catalogue Parquet (default data/catalogue/unified.parquet)")
    p.add_argument("--lon-limit", type=float, default=180.0,
                   help="refuse points with |lon| above this (the seed uses 174 for Kaguya)")
    p.add_argument("--lat-limit", type=float, default=90.0,
                   help="refuse points with |lat| above this (the seed uses 84 for Kaguya)")
    p.add_argument("--min-ref", type=int, default=3,
                   help="fewest reference objects for an estimate (default %(default)s)")
    p.add_argument("--out", default=None, type=output_file, metavar="FILE",
                   help="write the selection (CSV)")
    p.add_argument("--format", choices=("text", "json"), default="text")
    p.set_defaults(func=main)


def _p_grid(text: str) -> np.ndarray:
    from pipeline.science.idw import power_grid

    try:
        a, b, c = (float(t) for t in text.split(":"))
    except ValueError:
        raise InputError(None, f"--p-grid must be START:STOP:STEP, got {text!r}") from None
    try:
        return power_grid(a, b, c)
    except ValueError as exc:
        raise InputError(None, f"--p-grid {text!r}: {exc}") from None


def _write_selection(path: Path, cat, res: dict) -> None:
    import numpy as np

    from pipeline.io.atomic import atomic_write

    sel = res["selection"]
    cols = [c for c in ("id", "name", "source", "lat_deg", "lon_deg", "diameter_km", "xi",
                        "eta", "zeta", "octant") if c in cat.table.column_names]
    with atomic_write(path, newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(cols + ["h_km", "distance_km", "weight", "h_loo_km"])
        for k, i in enumerate(sel["index"]):
            vals = [cat.column(c)[i] for c in cols]
            vals = [f"{v:.6f}" if isinstance(v, float | np.floating) else v for v in vals]
            wr.writerow(vals + [f"{sel['h_km'][k]:.5f}", f"{sel['distance_km'][k]:.9g}",
                                f"{sel['weight'][k]:.9g}", f"{sel['h_loo_km'][k]:.5f}"])


def main(args) -> int:
    """Run ``heights``; return 0."""
    from pipeline.catalogue.catalogue import load_catalogue
    from pipeline.core.config import DEFAULT_DEM, R_MOON_KM
    from pipeline.geometry.dem import open_dem
    from pipeline.science.heights_comparison import SelectionTooLarge, heights_comparison

    lat, lon = args.lat, args.lon
    if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90:
        raise InputError(None, f"--lat must be in [-90, 90] and --lon finite, got {lat}, {lon}")
    lon = ((lon + 180.0) % 360.0) - 180.0
    if not (0 < args.lon_limit <= 180 and 0 < args.lat_limit <= 90):
        raise InputError(None, f"--lon-limit must be in (0, 180] and --lat-limit in (0, 90], got "
                               f"{args.lon_limit}, {args.lat_limit}")
    if args.min_ref < 1:
        raise InputError(None, f"--min-ref must be >= 1, got {args.min_ref}")
    if abs(lon) > args.lon_limit or abs(lat) > args.lat_limit:
        raise InputError(None, f"the point {lat}, {lon} is outside the limits "
                         f"|lat| <= {args.lat_limit}, |lon| <= {args.lon_limit}")
    if args.radius is None:
        radius, unit = DEFAULT_RADIUS_R, "R"
    else:
        radius, unit = args.radius, args.unit
    if not radius > 0:
        raise InputError(None, f"--radius must be > 0, got {radius}")
    r_km = radius_km(radius, unit)
    radius_r = radius if unit == "R" else r_km / R_MOON_KM
    power = args.power
    if power != "auto":
        try:
            power = float(power)
        except ValueError:
            raise InputError(None, f"--p must be 'auto' or a number, got {power!r}") from None
        if not power >= 0:
            raise InputError(None, "--p must be >= 0")
    grid = _p_grid(args.p_grid)
    cat = load_catalogue(args.catalogue)
    dem_path = Path(args.dem) if args.dem else DEFAULT_DEM
    dem = open_dem(dem_path)
    try:
        res = heights_comparison(lat, lon, cat, dem, radius_r=radius_r, shape=args.shape,
                                 power=power, p_grid=grid, min_ref=args.min_ref)
    except SelectionTooLarge as exc:
        raise InputError(None, f"--radius {radius:g} {unit}: {exc}") from None
    if args.out:
        _write_selection(Path(args.out), cat, res)
    if args.format == "json":
        out = {k: v for k, v in res.items() if k != "selection"}
        out["dem"] = str(dem_path)
        out["frame"] = "MOON_ME"
        out["selection_file"] = str(args.out)
        json.dump(out, sys.stdout, indent=1)
        print()
        return 0
    print(f"point {lat:.4f}, {lon:.4f} (octant {res['octant']}): {res['n_ref']} catalogue "
          f"objects in a {res['shape']} of {r_km:.1f} km ({r_km / R_MOON_KM:.4g} R); "
          f"DEM {dem_path.name}")
    print(f"{'P':>6}{'RMS':>9}{'H_N':>9}{'H':>9}{'delta':>9}{'sigma':>9}   (km; P = IDW power"
          f"{', chosen by leave-one-out' if args.power == 'auto' else ''})")
    print(f"{res['P']:>6.2f}{res['RMS_km']:>9.3f}{res['H_N_km']:>9.3f}{res['H_km']:>9.3f}"
          f"{res['delta_km']:>9.3f}{res['sigma_km']:>9.3f}")
    if args.out:
        print(f"selection written to {args.out}", file=sys.stderr)
    return 0
