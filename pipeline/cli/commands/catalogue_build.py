"""``selenofix catalogue build``: merge the source crater catalogues into the unified one."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from pipeline.cli.commands._lazy import help_epilog
from pipeline.cli.commands._paths import output_file
from pipeline.core.errors import InputError


def register(add) -> None:
    """Add ``catalogue build`` to the command line."""
    p = add(("catalogue", "build"), help="build the unified crater catalogue (Parquet) from "
            "the heterogeneous source catalogues, with LOLA heights")
    p.add_argument("--sources", required=True, metavar="DIR",
                   help="folder of the source CSV files (e.g. ../shared/data/catalogues)")
    p.add_argument("--dem", required=True, metavar="FILE",
                   help="DEM sampled at the crater centres (e.g. data/dem/LDEM_4.LBL)")
    p.add_argument("--out", default="data/catalogue/unified.parquet", type=output_file,
                   metavar="FILE",
                   help="output Parquet file (default: %(default)s)")
    p.add_argument("--use", default=None, metavar="LIST",
                   help="comma-separated sources to use (default and choices: below)")
    p.add_argument("--k", type=float, default=None,
                   help="match if centre distance < K * mean diameter (default: below)")
    p.add_argument("--max-diameter-ratio", type=float, default=None,
                   help="match if larger/smaller diameter <= this (default: below)")
    p.add_argument("--no-regional-correction", action="store_true",
                   help="keep every source's positions as they are (default: correct the "
                   "regional errors listed below)")
    help_epilog(p, _defaults_text)
    p.set_defaults(func=main)


def _defaults_text() -> str:
    """The defaults that :mod:`pipeline.catalogue.build` owns, for ``--help``."""
    from pipeline.catalogue import build as cb

    regional = ", ".join(f"{t} against {'/'.join(r)}" for t, r in cb.REGIONAL_CORRECTION.items())
    return (f"sources: {', '.join(cb.SOURCE_SPECS)}\n"
            f"defaults: --use {','.join(cb.DEFAULT_SOURCES)} --k {cb.MATCH_K} "
            f"--max-diameter-ratio {cb.MATCH_MAX_DIAMETER_RATIO}\n"
            f"regional correction: {regional}")


def main(args) -> int:
    """Build the catalogue, write it, print a JSON summary; return 0."""
    from pipeline.catalogue import build as cb
    from pipeline.geometry.dem import open_dem

    if args.use is None:
        args.use = ",".join(cb.DEFAULT_SOURCES)
    if args.k is None:
        args.k = cb.MATCH_K
    if args.max_diameter_ratio is None:
        args.max_diameter_ratio = cb.MATCH_MAX_DIAMETER_RATIO

    if not args.k > 0 or not args.max_diameter_ratio > 1:
        raise InputError(None, "--k must be > 0 and --max-diameter-ratio > 1")
    kinds = [s.strip() for s in args.use.split(",") if s.strip()]
    sources = cb.find_sources(args.sources, kinds=kinds)
    dem = open_dem(args.dem)
    command = shlex.join([
        "selenofix", "catalogue", "build", "--sources", str(args.sources), "--dem",
        str(args.dem), "--out", str(args.out), "--use", ",".join(kinds), "--k", str(args.k),
        "--max-diameter-ratio", str(args.max_diameter_ratio)]
        + (["--no-regional-correction"] if args.no_regional_correction else []))
    table = cb.build_catalogue(
        sources, dem, k=args.k, max_diameter_ratio=args.max_diameter_ratio,
        regional_correction=None if args.no_regional_correction else cb.REGIONAL_CORRECTION,
        command=command)
    out = cb.write_catalogue(table, args.out)
    meta = json.loads(table.schema.metadata[cb.METADATA_KEY.encode()])
    summary = {"out": str(out), "bytes": Path(out).stat().st_size, **meta["counts"],
               "regional_correction": meta["regional_correction"]}
    print(json.dumps(summary, indent=1))
    return 0
