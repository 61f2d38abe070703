"""``selenofix catalogue build-index``: the triad index for lost-in-space identification."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from pipeline.cli.commands._paths import output_file


def register(add) -> None:
    p = add(("catalogue", "build-index"),
            help="build the crater-triad invariant index used by identify's lost-in-space mode")
    p.add_argument("--catalogue", default=None,
                   help="catalogue Parquet (default: data/catalogue/unified.parquet)")
    p.add_argument("--out", required=True, type=output_file, help="index file to write (.npz)")
    p.add_argument("--d-min-km", type=float, default=4.0, help="smallest crater diameter (4)")
    p.add_argument("--d-max-km", type=float, default=80.0, help="largest crater diameter (80)")
    p.add_argument("--side-min-km", type=float, default=10.0, help="shortest longest side (10)")
    p.add_argument("--side-max-km", type=float, default=70.0, help="longest triad side (70)")
    p.add_argument("--max-neighbours", type=int, default=20,
                   help="neighbours per crater forming triads (20)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pipeline.catalogue.catalogue import load_catalogue
    from pipeline.core.errors import InputError
    from pipeline.identify.triad_index import IndexParams, build_triad_index, save_index
    from pipeline.run.store import resource_digest

    if not str(args.out).endswith(".npz"):
        raise InputError(args.out, "the index file name must end in .npz")
    try:
        params = IndexParams(d_min_km=args.d_min_km, d_max_km=args.d_max_km,
                             side_min_km=args.side_min_km, side_max_km=args.side_max_km,
                             max_neighbours=args.max_neighbours)
    except ValueError as exc:
        raise InputError(None, str(exc)) from None
    cat = load_catalogue(args.catalogue)
    t0 = time.perf_counter()
    digest = resource_digest(cat.path) if cat.path is not None else ""
    try:
        index = build_triad_index(cat.xyz_km, cat.column("diameter_km"), cat.column("id"),
                                  params=params, catalogue_digest=digest)
    except ValueError as exc:
        raise InputError(cat.path, str(exc)) from None
    save_index(index, args.out)
    size = Path(args.out).stat().st_size
    print(f"{len(index)} triads of {index.meta['n_craters']} craters -> {args.out} "
          f"({size / 1e6:.1f} MB, {time.perf_counter() - t0:.1f} s)")
    return 0
