"""``selenofix catalogue cof``: centre-of-figure offset from a DEM or the catalogue (seed eq. 8-9).

Fits real 4-pi normalised spherical harmonics to the heights of a lunar DEM (LDEM_4, GLD100,
ULCN2005 ... through :func:`pipeline.geometry.dem.open_dem`) or of the unified catalogue's objects
(``h_km``, averaged in equal-angle bins and weighted by bin area) and prints the offset of the
centre of figure from the frame origin (the centre of mass), ``sqrt(3) (C11, S11, C10)`` along
ME x, y, z, beside the seed's Table 1 and the published LOLA value. See
``docs/catalogue-science.md`` for the axis naming of the seed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pipeline.core.errors import InputError

#: Seed Table 1 (Andreev & Nefedyev 2020), km, in the seed's labels (d_xi, d_eta, d_zeta);
#: by the values these are the ME (x, y, z) components: see docs/catalogue-science.md.
SEED_TABLE1 = {
    "Clementine": (-1.82, -0.72, -0.62),
    "Kaguya": (-1.78, -0.76, +0.25),
    "seed catalogue": (-1.59, -0.79, +0.43),
}

#: CoF - CoM from LOLA topography (Smith et al. 2010, GRL 37, L18204), km, ME x, y, z.
LOLA_PUBLISHED = (-1.775, -0.731, +0.237)


def register(add) -> None:
    """Add ``catalogue cof`` to the command line."""
    p = add(("catalogue", "cof"), help="centre-of-figure offset from the degree-1 spherical "
            "harmonics of a DEM or of the catalogue heights")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--dem", default=None, metavar="FILE",
                     help="DEM (PDS3 .LBL, ISIS3 .cub, GeoTIFF; default data/dem/LDEM_4.LBL)")
    src.add_argument("--catalogue", nargs="?", const="", default=None, metavar="FILE",
                     help="use the heights of the catalogue objects (default catalogue "
                     "when no FILE)")
    p.add_argument("--degree", type=int, default=None,
                   help="maximum degree N (default 10 for a DEM, 4 for the catalogue)")
    p.add_argument("--bin-deg", type=float, default=5.0,
                   help="catalogue: bin size in degrees for the area weighting (default 5)")
    p.add_argument("--format", choices=("text", "json"), default="text")
    p.set_defaults(func=main)


def cof_from_dem(path, *, degree: int = 10) -> dict:
    """Fit a DEM; return the result record (see :func:`main`)."""
    import numpy as np

    from pipeline.geometry.dem import open_dem
    from pipeline.geometry.selenography import R_MOON_KM
    from pipeline.science.harmonics import cof_offset, fit_sh_raster

    dem = open_dem(path)
    if dem.geometry != "cylindrical":
        raise InputError(path, f"a global cylindrical DEM is needed, this one is {dem.geometry}")
    lat, lon, h = dem.grid()
    if np.isnan(h).mean() > 0.05:
        raise InputError(path, f"{100 * np.isnan(h).mean():.0f} % of the DEM is nodata: the "
                         "harmonic fit needs (nearly) global coverage")
    try:
        coef, method = fit_sh_raster(lat, lon, h, degree=degree)
    except ValueError as exc:
        raise InputError(path, str(exc)) from None
    off, sig = cof_offset(coef)
    return {"input": str(path), "kind": "dem", "digest": dem.digest, "method": method,
            "degree": degree, "offset_km": off, "sigma_km": sig,
            "mean_radius_km": R_MOON_KM + coef.c[0, 0], "rms_km": coef.rms,
            "n_samples": coef.n_samples}


def cof_from_catalogue(path=None, *, degree: int = 4, bin_deg: float = 5.0) -> dict:
    """Fit the catalogue objects' heights, binned; return the result record."""
    import numpy as np

    from pipeline.catalogue.catalogue import load_catalogue
    from pipeline.geometry.selenography import R_MOON_KM
    from pipeline.science.harmonics import cell_area_weights, cof_offset, fit_sh_points

    if not (0.1 <= bin_deg <= 30) or (180 / bin_deg) % 1:  # 0.1 deg: 6.5 M cells
        raise InputError(None, f"--bin-deg must be 0.1..30 and divide 180 (e.g. 1, 2, 5), "
                               f"got {bin_deg}")
    cat = load_catalogue(path or None)
    lat = cat.column("lat_deg").astype(float)
    lon = cat.column("lon_deg").astype(float)
    h = cat.column("h_km").astype(float)
    ok = np.isfinite(h)
    lat, lon, h = lat[ok], lon[ok], h[ok]
    n_lat, n_lon = int(round(180 / bin_deg)), int(round(360 / bin_deg))
    i = np.clip(((lat + 90) / bin_deg).astype(int), 0, n_lat - 1)
    j = np.clip(((lon + 180) / bin_deg).astype(int), 0, n_lon - 1)
    k = i * n_lon + j
    cnt = np.bincount(k, minlength=n_lat * n_lon)
    tot = np.bincount(k, weights=h, minlength=n_lat * n_lon)
    cells = np.flatnonzero(cnt)
    clat = -90 + (cells // n_lon + 0.5) * bin_deg
    clon = -180 + (cells % n_lon + 0.5) * bin_deg
    try:
        coef = fit_sh_points(clat, clon, tot[cells] / cnt[cells], degree=degree,
                             weights=cell_area_weights(clat, dlat_deg=bin_deg))
    except ValueError as exc:
        raise InputError(cat.path, str(exc)) from None
    off, sig = cof_offset(coef)
    return {"input": str(cat.path), "kind": "catalogue", "method": "least-squares, binned",
            "degree": degree, "bin_deg": bin_deg, "n_objects": int(ok.sum()),
            "bin_coverage": float(len(cells) / (n_lat * n_lon)), "offset_km": off,
            "sigma_km": sig, "mean_radius_km": R_MOON_KM + coef.c[0, 0], "rms_km": coef.rms,
            "n_samples": coef.n_samples}


def _jsonable(rec: dict) -> dict:
    import numpy as np

    out = {}
    for k, v in rec.items():
        if isinstance(v, np.ndarray):
            v = [float(x) for x in v]
        elif isinstance(v, np.floating):
            v = float(v)
        out[k] = v
    return out


def main(args) -> int:
    """Run ``catalogue cof``; return 0."""
    import numpy as np

    from pipeline.core.config import DEFAULT_DEM

    if args.degree is not None and not 1 <= args.degree <= 60:
        raise InputError(None, f"--degree must be in 1..60, got {args.degree}")
    if args.catalogue is not None:
        rec = cof_from_catalogue(args.catalogue, degree=args.degree or 4, bin_deg=args.bin_deg)
    else:
        path = Path(args.dem) if args.dem else DEFAULT_DEM
        if not path.exists():
            raise InputError(path, "DEM not found")
        rec = cof_from_dem(path, degree=args.degree or 10)
    off = np.asarray(rec["offset_km"])
    lola = np.array(LOLA_PUBLISHED)
    out = {"offset_km": [round(float(x), 5) for x in off], "frame": "MOON_ME"}
    out.update({k: v for k, v in _jsonable(rec).items() if k != "offset_km"})
    out["offset_norm_km"] = float(np.linalg.norm(off))
    out["seed_axes"] = {"note": "the seed's Table 1 labels (d_xi, d_eta, d_zeta) hold the ME "
                        "(x, y, z) components; in the seed's eq. 1 naming they are "
                        "(d_zeta, d_xi, d_eta)",
                        "delta_xi_km": float(off[0]), "delta_eta_km": float(off[1]),
                        "delta_zeta_km": float(off[2])}
    out["reference"] = {"lola_smith2010_km": list(LOLA_PUBLISHED),
                        "seed_table1_km": {k: list(v) for k, v in SEED_TABLE1.items()}}
    out["difference_from_lola_km"] = [round(float(x), 5) for x in off - lola]
    if args.format == "json":
        json.dump(out, sys.stdout, indent=1)
        print()
        return 0
    sig = rec.get("sigma_km")
    print(f"centre-of-figure offset from {rec['input']} ({rec['kind']}, {rec['method']}, "
          f"degree {rec['degree']}): mean radius {rec['mean_radius_km']:.4f} km, fit RMS "
          f"{rec['rms_km']:.3f} km")
    head = f"{'axis (ME)':<22}{'this':>9}{'LOLA 2010':>11}"
    head += "".join(f"{k:>16}" for k in SEED_TABLE1)
    print(head)
    labels = ["x (toward Earth) dxi", "y (east)        deta", "z (north)      dzeta"]
    for a in range(3):
        val = f"{off[a]:9.3f}"
        row = f"{labels[a]:<22}{val}{lola[a]:>11.3f}"
        row += "".join(f"{v[a]:>16.2f}" for v in SEED_TABLE1.values())
        if sig is not None:
            row += f"   +-{sig[a]:.3f} (formal)"
        print(row)
    print(f"|offset| = {np.linalg.norm(off):.3f} km; this - LOLA = "
          f"({', '.join(f'{d:+.3f}' for d in off - lola)}) km")
    return 0
