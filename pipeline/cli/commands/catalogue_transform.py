"""``selenofix catalogue transform SOURCE --to REFERENCE``: one catalogue in another's system.

Cross-matches the two catalogues, fits and compares the models of the seed's eq. 2
(:func:`pipeline.science.transform.compare_models`: rigid, affine, floating polynomials of degree 2
and 3 chosen by full enumeration of their term subsets), prints parameters with sigmas, RMS,
cross-validated RMS, the improvement over the rigid model and the Gauss-Markov diagnostics,
then writes the source catalogue transformed into the reference system (``--out``).

SOURCE and REFERENCE are source names inside the unified catalogue (``head2010``, ``lroc``,
``iau2015``, ``wang2022``, ``salamuniccar``: the per-source positions are kept in its
``members`` column) or CSV files with latitude, longitude and diameter columns.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

from pipeline.cli.commands._paths import output_file
from pipeline.core.errors import InputError

MODELS = ("best", "rigid", "similarity", "affine", "poly2", "poly3")

_LAT = ("lat_deg", "lat", "latitude", "center_lat", "lat0")
_LON = ("lon_deg", "lon", "long", "longitude", "center_lon_e180", "center_lon", "lon0")
_DIAM = (("diameter_km", 1.0), ("diam_km", 1.0), ("diameter (km)", 1.0), ("diameter", 1.0),
         ("diameter_m", 1e-3))
_ID = ("id", "source_id", "name", "index")


def register(add) -> None:
    """Add ``catalogue transform`` to the command line."""
    p = add(("catalogue", "transform"), help="cross-match a catalogue with a reference, fit "
            "rigid/affine/floating-polynomial transformations, write it in the reference system")
    p.add_argument("source", metavar="SOURCE", help="source name in the unified catalogue "
                   "(head2010, lroc, iau2015, wang2022, salamuniccar) or a CSV file")
    p.add_argument("--to", dest="reference", required=True, metavar="REFERENCE",
                   help="reference: a source name or a CSV file")
    p.add_argument("--out", default=None, type=output_file, metavar="FILE",
                   help="write the transformed source catalogue here (CSV)")
    p.add_argument("--report", default=None, metavar="FILE", help="write the JSON report here")
    p.add_argument("--catalogue", default=None, metavar="FILE",
                   help="unified catalogue Parquet (default: data/catalogue/unified.parquet)")
    p.add_argument("--model", choices=MODELS, default="best",
                   help="model used for --out (best: least cross-validated RMS)")
    p.add_argument("--criterion", choices=("bic", "aic", "cv", "rms"), default="bic",
                   help="how the floating polynomial's terms are chosen (default: %(default)s)")
    p.add_argument("--degrees", default="2,3", help="polynomial degrees to enumerate, e.g. 2,3")
    p.add_argument("--robust", choices=("huber", "tukey", "none"), default="huber")
    p.add_argument("--sigma-frac", type=float, default=0.05,
                   help="a priori centre error as a fraction of the diameter (default 0.05)")
    p.add_argument("--match", choices=("auto", "unified", "nearest"), default="auto",
                   help="pairs from the unified catalogue's groups, or mutual nearest "
                   "neighbours (auto: unified when both are unified sources)")
    p.add_argument("--max-sep", type=float, default=0.5,
                   help="nearest-neighbour matching: largest centre distance / mean diameter")
    p.add_argument("--min-pairs", type=int, default=30)
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--format", choices=("text", "json"), default="text")
    p.set_defaults(func=main)


# --------------------------------------------------------------------------- loading


def _guess_spec(path: Path):
    from pipeline.catalogue.build import SourceSpec

    try:
        with open(path, newline="", encoding="utf-8") as fh:
            header = next(csv.reader(fh))
    except (OSError, UnicodeDecodeError, StopIteration, csv.Error) as exc:
        raise InputError(path, f"cannot read a CSV header ({exc})") from None
    low = {h.strip().lower(): h for h in header}

    def pick(cands, what):
        for c in cands:
            if c in low:
                return low[c]
        raise InputError(path, f"no {what} column (looked for {', '.join(cands)})")

    lat = pick(_LAT, "latitude")
    lon = pick(_LON, "longitude")
    diam, scale = None, 1.0
    for c, f in _DIAM:
        if c in low:
            diam, scale = low[c], f
            break
    if diam is None:
        raise InputError(path, "no diameter column (diameter_km, Diam_km, diameter, ...)")
    ident = next((low[c] for c in _ID if c in low), None)
    return SourceSpec(path.stem, path.name, lat, lon, diam, diameter_scale_km=scale,
                      id_column=ident)


def load_positions(spec: str, *, catalogue=None) -> dict:
    """One catalogue's objects: a unified-catalogue source name or a CSV file.

    Parameters
    ----------
    spec : str
        Source name (as in the unified catalogue's ``members``) or a CSV path.
    catalogue : pipeline.catalogue.catalogue.Catalogue, optional
        The unified catalogue (needed for source names).

    Returns
    -------
    dict
        ``name``, ``source_id`` (N,), ``lat_deg``, ``lon_deg``, ``diameter_km`` (N,) and
        ``group`` (N,) the unified row id of each object (None for CSV files).
    """
    import numpy as np

    from pipeline.catalogue.build import read_source

    path = Path(spec)
    if path.suffix.lower() == ".csv" or path.is_file():
        d = read_source(path, _guess_spec(path))
        return {"name": path.stem, "source_id": d["source_id"], "lat_deg": d["lat_deg"],
                "lon_deg": d["lon_deg"], "diameter_km": d["diameter_km"], "group": None}
    if catalogue is None:
        raise InputError(None, f"{spec!r} is not a file and no catalogue is loaded")
    members = catalogue.table.column("members").to_pylist()
    ids = catalogue.column("id")
    rows = [(gid, m) for gid, ms in zip(ids, members, strict=True) for m in ms
            if m["source"] == spec]
    if not rows:
        known = sorted({m["source"] for ms in members[:: max(1, len(members) // 2000)]
                        for m in ms} | set(catalogue.column("source")))
        raise InputError(catalogue.path, f"no source {spec!r} in the catalogue (known: "
                         f"{', '.join(known)}) and no such file")
    return {
        "name": spec,
        "source_id": np.array([m["source_id"] for _, m in rows], dtype=object),
        "lat_deg": np.array([m["lat_deg"] for _, m in rows], dtype=float),
        "lon_deg": np.array([m["lon_deg"] for _, m in rows], dtype=float),
        "diameter_km": np.array([m["diameter_km"] for _, m in rows], dtype=float),
        "group": np.array([g for g, _ in rows], dtype=object),
    }


def match_pairs(src: dict, ref: dict, *, how: str = "auto", max_sep: float = 0.5):
    """Index pairs (i_src, i_ref) of the same craters in two loaded catalogues."""
    import numpy as np

    from pipeline.geometry.selenography import latlon_to_xyz
    from pipeline.science.transform import crossmatch

    if how == "auto":
        how = "unified" if src["group"] is not None and ref["group"] is not None else "nearest"
    if how == "unified":
        if src["group"] is None or ref["group"] is None:
            raise InputError(None, "--match unified needs two sources of the unified catalogue")
        pos = {g: i for i, g in enumerate(ref["group"])}
        i_src = np.array([i for i, g in enumerate(src["group"]) if g in pos], dtype=int)
        i_ref = np.array([pos[src["group"][i]] for i in i_src], dtype=int)
        return i_src, i_ref, how
    ys = latlon_to_xyz(src["lat_deg"], src["lon_deg"])
    xs = latlon_to_xyz(ref["lat_deg"], ref["lon_deg"])
    i_src, i_ref = crossmatch(ys, src["diameter_km"], xs, ref["diameter_km"], max_sep=max_sep)
    return i_src, i_ref, how


# --------------------------------------------------------------------------- run


def run_transform(src: dict, ref: dict, *, how="auto", max_sep=0.5, sigma_frac=0.05,
                  robust="huber", degrees=(2, 3), criterion="bic", folds=5, seed=0,
                  min_pairs=30):
    """Match, fit and compare; return (report dict, list of ModelResult, pairs)."""
    import numpy as np

    from pipeline.core.config import R_MOON_KM
    from pipeline.geometry.selenography import latlon_to_xyz
    from pipeline.science.transform import compare_models, prior_weights

    i_src, i_ref, how = match_pairs(src, ref, how=how, max_sep=max_sep)
    if len(i_src) < min_pairs:
        raise InputError(None, f"only {len(i_src)} matched craters between {src['name']} and "
                         f"{ref['name']} (need {min_pairs})")
    y = latlon_to_xyz(src["lat_deg"][i_src], src["lon_deg"][i_src])
    x = latlon_to_xyz(ref["lat_deg"][i_ref], ref["lon_deg"][i_ref])
    dsrc, dref = src["diameter_km"][i_src], ref["diameter_km"][i_ref]
    w = prior_weights(dsrc, dref, sigma_frac=sigma_frac)
    hr = np.column_stack([y / R_MOON_KM, np.log(0.5 * (dsrc + dref))])
    models = compare_models(y, x, weights=w, robust=robust, degrees=degrees,
                            criterion=criterion, cv_folds=folds, seed=seed,
                            hetero_regressors=hr, tangential=True)
    rigid = models[0]
    lat = src["lat_deg"][i_src]
    lon = src["lon_deg"][i_src]
    sep = np.linalg.norm(x - y, axis=1)
    report = {
        "source": src["name"], "reference": ref["name"], "frame": "MOON_ME",
        "matching": how, "n_source": int(len(src["lat_deg"])),
        "n_reference": int(len(ref["lat_deg"])), "n_matched": int(len(i_src)),
        "n_outliers": int(np.count_nonzero(rigid.fit.weights < 0.5 * w)),
        "coverage": {"lat_deg": [float(lat.min()), float(lat.max())],
                     "lon_deg": [float(lon.min()), float(lon.max())],
                     "diameter_km": [float(dsrc.min()), float(dsrc.max())]},
        "median_separation_km": float(np.median(sep)),
        "median_separation_frac_d": float(np.median(sep / (0.5 * (dsrc + dref)))),
        "weights": f"1 / ((f D_src)^2 + (f D_ref)^2 + 0.1^2), f = {sigma_frac}; IRLS {robust}",
        "criterion": criterion, "cv_folds": folds, "seed": seed,
        "models": [],
    }
    for m in models:
        d = m.to_dict()
        d["improvement_vs_rigid_pct"] = 100 * (1 - m.rms_km / rigid.rms_km)
        d["cv_improvement_vs_rigid_pct"] = 100 * (1 - m.cv_rms_km / rigid.cv_rms_km)
        report["models"].append(d)
    best = min(models, key=lambda m: m.cv_rms_km)
    report["best_by_cv"] = best.name
    return report, models, (i_src, i_ref)


def _fmt_p(v):
    return "-" if v is None else (f"{v:.1e}" if v < 1e-3 else f"{v:.3f}")


def format_report(report: dict) -> str:
    """Human-readable report (models table, parameters, diagnostics)."""
    lines = [f"{report['source']} -> {report['reference']}: {report['n_matched']} matched "
             f"({report['matching']}), {report['n_outliers']} down-weighted by IRLS; median "
             f"separation {report['median_separation_km']:.3f} km "
             f"({100 * report['median_separation_frac_d']:.1f} % of D)",
             f"{'model':<11}{'k':>4}{'RMS km':>10}{'CV RMS':>10}{'dRMS %':>8}{'dCV %':>8}"
             f"{'s0':>8}{'normal p':>10}{'BP p':>9}{'cond':>10}"]
    for m in report["models"]:
        dg = m["diagnostics"]
        lines.append(
            f"{m['name']:<11}{m['n_params']:>4}{m['rms_km']:>10.4f}{m['cv_rms_km']:>10.4f}"
            f"{m['improvement_vs_rigid_pct']:>8.2f}{m['cv_improvement_vs_rigid_pct']:>8.2f}"
            f"{m['s0']:>8.4f}{_fmt_p(dg.get('normality', {}).get('dagostino_p')):>10}"
            f"{_fmt_p(dg.get('breusch_pagan', {}).get('p')):>9}"
            f"{dg.get('condition_number', float('nan')):>10.3g}")
    for m in report["models"]:
        if m["name"] in ("rigid", "similarity", "affine"):
            lines.append(f"{m['name']} parameters (value +- sigma):")
            lines.append("  " + "  ".join(f"{k}={v[0]:.5g}+-{v[1]:.2g}"
                                          for k, v in m["params"].items()))
        elif m["terms"] is not None:
            lines.append(f"{m['name']} terms ({report['criterion']}): " + "; ".join(
                f"d{a}: {' '.join(t) or '-'}" for a, t in zip("xyz", m["terms"], strict=True)))
            if m.get("selection"):
                lines.append(f"  {m['name']} subsets by criterion (terms dx/dy/dz, RMS, CV RMS "
                             "km): " + "; ".join(
                                 f"{c}: {'/'.join(map(str, v['n_terms']))} "
                                 f"{v['rms_km']:.4f} {v['cv_rms_km']:.4f}"
                                 for c, v in m["selection"].items()))
    lines.append(f"best by cross-validated RMS: {report['best_by_cv']}")
    return "\n".join(lines)


def write_transformed(path: Path, src: dict, fit, model_name: str, in_fit) -> int:
    """Write the source catalogue in the reference system (CSV, atomically)."""
    import numpy as np

    from pipeline.core.config import R_MOON_KM
    from pipeline.geometry.selenography import latlon_to_xyz, xyz_to_latlon
    from pipeline.io.atomic import atomic_write

    y = latlon_to_xyz(src["lat_deg"], src["lon_deg"])
    x = fit.apply(y)
    x = x / np.linalg.norm(x, axis=1, keepdims=True) * R_MOON_KM  # directions: on the sphere
    lat, lon, _ = xyz_to_latlon(x)
    shift = np.linalg.norm(x - y, axis=1)
    with atomic_write(path, newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["source", "source_id", "lat_deg", "lon_deg", "diameter_km",
                     "lat_orig_deg", "lon_orig_deg", "shift_km", "x_km", "y_km", "z_km",
                     "model", "in_fit"])
        for i in range(len(lat)):
            wr.writerow([src["name"], src["source_id"][i], f"{lat[i]:.6f}", f"{lon[i]:.6f}",
                         f"{src['diameter_km'][i]:.4f}", f"{src['lat_deg'][i]:.6f}",
                         f"{src['lon_deg'][i]:.6f}", f"{shift[i]:.4f}", f"{x[i, 0]:.4f}",
                         f"{x[i, 1]:.4f}", f"{x[i, 2]:.4f}", model_name, int(in_fit[i])])
    return len(lat)


def main(args) -> int:
    """Run ``catalogue transform``; return 0."""
    import numpy as np

    from pipeline.catalogue.catalogue import load_catalogue

    try:
        degrees = tuple(int(d) for d in str(args.degrees).split(",") if d.strip())
    except ValueError:
        raise InputError(None, f"--degrees must be integers like 2,3, got {args.degrees!r}") \
            from None
    if any(d not in (2, 3) for d in degrees):
        raise InputError(None, "--degrees takes 2 and/or 3")
    if not (args.sigma_frac > 0 and math.isfinite(args.sigma_frac)):
        raise InputError(None, "--sigma-frac must be > 0")
    if args.folds < 2:
        raise InputError(None, f"--folds must be >= 2, got {args.folds}")
    if not (args.max_sep > 0 and math.isfinite(args.max_sep)):
        raise InputError(None, f"--max-sep must be > 0, got {args.max_sep}")
    if args.min_pairs < 1:
        raise InputError(None, f"--min-pairs must be >= 1, got {args.min_pairs}")
    need_cat = not (Path(args.source).is_file() and Path(args.reference).is_file())
    cat = load_catalogue(args.catalogue) if need_cat else None
    src = load_positions(args.source, catalogue=cat)
    ref = load_positions(args.reference, catalogue=cat)
    try:
        report, models, (i_src, _) = run_transform(
            src, ref, how=args.match, max_sep=args.max_sep, sigma_frac=args.sigma_frac,
            robust=args.robust, degrees=degrees, criterion=args.criterion, folds=args.folds,
            seed=args.seed, min_pairs=args.min_pairs)
    except ValueError as exc:  # what these pairs cannot give (more folds than pairs, ...)
        raise InputError(None, f"{src['name']} -> {ref['name']}: {exc}") from None
    if args.format == "json":
        json.dump(report, sys.stdout, indent=1)
        print()
    else:
        print(format_report(report))
    if args.report:
        Path(args.report).write_text(json.dumps(report, indent=1) + "\n")
    if args.out:
        name = report["best_by_cv"] if args.model == "best" else args.model
        chosen = [m for m in models if m.name == name]
        if not chosen:
            raise InputError(None, f"model {name!r} was not fitted (positions on the sphere "
                             "have no similarity model; check --degrees)")
        in_fit = np.zeros(len(src["lat_deg"]), bool)
        in_fit[i_src] = True
        n = write_transformed(Path(args.out), src, chosen[0].fit, name, in_fit)
        print(f"wrote {n} craters of {src['name']} in the system of {ref['name']} "
              f"({name}) to {args.out}", file=sys.stderr)
    return 0
