"""Run ``catalogue transform`` for every pair of unified-catalogue sources; print a table.

Usage: ``python scripts/catalogue_transform_pairs.py [--out FILE.json] [--catalogue FILE]``.
The Markdown table it prints is the one in ``docs/catalogue-science.md``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

from pipeline.catalogue.catalogue import load_catalogue
from pipeline.cli.commands.catalogue_transform import load_positions, run_transform
from pipeline.core.errors import InputError

SOURCES = ("head2010", "lroc", "iau2015", "wang2022", "salamuniccar")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=None)
    ap.add_argument("--catalogue", default=None)
    ap.add_argument("--criterion", default="bic")
    args = ap.parse_args()
    cat = load_catalogue(args.catalogue)
    loaded = {s: load_positions(s, catalogue=cat) for s in SOURCES}
    reports = []
    print("| source -> reference | matched | rigid RMS km | rot (arcsec) | offset x0,y0,z0 km "
          "| affine dRMS % | poly2 dRMS % (CV) | poly3 dRMS % (CV) | best (CV) | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for a, b in itertools.combinations(SOURCES, 2):
        t0 = time.perf_counter()
        try:
            rep, _, _ = run_transform(loaded[a], loaded[b], criterion=args.criterion)
        except InputError as exc:
            print(f"| {a} -> {b} | {exc} | | | | | | | | |")
            continue
        dt = time.perf_counter() - t0
        reports.append(rep)
        m = {x["name"]: x for x in rep["models"]}
        r = m["rigid"]["params"]
        rot = "/".join(f"{r[k][0]:.1f}+-{r[k][1]:.1f}" for k in
                       ("rot_x_arcsec", "rot_y_arcsec", "rot_z_arcsec"))
        off = "/".join(f"{r[k][0]:.3f}+-{r[k][1]:.3f}" for k in ("x0_km", "y0_km", "z0_km"))

        def imp(name, m=m):
            return (f"{m[name]['improvement_vs_rigid_pct']:.2f} "
                    f"({m[name]['cv_improvement_vs_rigid_pct']:.2f})")

        print(f"| {a} -> {b} | {rep['n_matched']} | {m['rigid']['rms_km']:.3f} | {rot} | {off} "
              f"| {imp('affine')} | {imp('poly2')} | {imp('poly3')} | {rep['best_by_cv']} "
              f"| {dt:.1f} |")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(reports, fh, indent=1)


if __name__ == "__main__":
    main()
