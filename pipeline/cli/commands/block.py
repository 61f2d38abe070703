"""``selenofix block OUT``: the joint adjustment of the frames of a strip or block that
overlap (:mod:`pipeline.block`).

Every image folder under ``OUT`` (``OUT/<image_id>`` with a ``fix.json``; or the folders
named) is a frame: its resect fix (a ``no_fix`` that kept its ``rejected_estimate`` too), its
inliers, its sidecar's time and its corrected image. Frames without an estimate, and frames
that do not belong (off the others' orbit, or whose craters do not fit the block), are left
out with their reason. Writes ``OUT/block/`` (or ``--out``): ``<image_id>.fix.json`` (the
joint fix, ``"source": "block"``), ``block_cnet.pvl`` (ISIS control network: craters and tie
points), ``block.json`` and ``report.html``. See ``docs/block.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.cli.commands._paths import output_folder
from pipeline.core.errors import InputError
from pipeline.run.run_folders import (
    checked_input,
    image_dirs,
    read_json,
    resect_dir,
    run_dem,
    stage_dir,
)

__all__ = ["register", "main", "read_records"]


def register(add) -> None:
    """Register ``block`` with the command line."""
    p = add(("block",), help="jointly adjust the overlapping frames of a strip or block: "
                             "OUT/block/<image_id>.fix.json, a control network, a report")
    p.add_argument("folders", nargs="+", type=Path, metavar="OUT",
                   help="OUT folders of selenofix run (or OUT/<image_id> folders)")
    p.add_argument("--out", type=output_folder, default=None,
                   help="where to write (default: OUT/block of the first OUT)")
    p.add_argument("--no-ties", action="store_true",
                   help="no image matching: craters and orbit only")
    p.add_argument("--regional-sigma-km", type=float, default=None,
                   help="the catalogue's regional error, east and north, km (default 0.25; "
                        "0: none)")
    p.add_argument("--alpha", type=float, default=1e-4,
                   help="p-value threshold of the tests that isolate a frame (default 1e-4)")
    p.add_argument("--dem", type=Path, default=None,
                   help="DEM for the tie points (default: the runs' dem.path)")
    p.set_defaults(func=main)



def read_records(dirs: list[Path]):
    """The frames of the image folders ``dirs``, and the catalogue path their fixes used.

    Returns
    -------
    records : list of pipeline.block.frames.FrameRecord
    catalogue_path : Path or None
    """
    from pipeline.block.frames import read_frame

    records, cat_path = [], None
    for image_dir in dirs:
        fix = read_json(image_dir / "fix.json")
        stages = fix.get("stages") or {}
        correct = stage_dir(image_dir, "correct", stages.get("correct"))
        if stages.get("resect"):
            rdir = resect_dir(image_dir, fix)
            manifest = read_json(rdir / "manifest.json")
            meta = checked_input(manifest, "meta", rdir / "manifest.json")
            path = checked_input(manifest, "catalogue", rdir / "manifest.json")
            if cat_path is not None and path.resolve() != cat_path.resolve():
                raise InputError(path, f"another catalogue than {cat_path} (one block, one "
                                       "catalogue)")
            cat_path = path
            records.append(read_frame(image_dir, resect_dir=rdir, meta=meta,
                                      correct_dir=correct,
                                      stamp=str(manifest.get("finished_utc", ""))[:19],
                                      config=manifest.get("config") or {}, fix=fix))
        else:
            run = read_json(image_dir / "run.json")
            meta = Path(run.get("meta") or "")
            if not meta.is_file():
                raise InputError(image_dir / "run.json", "names no sidecar that exists")
            records.append(read_frame(image_dir, resect_dir=None, meta=meta,
                                      correct_dir=correct, fix=fix))
    return records, cat_path


def main(args: argparse.Namespace) -> int:
    """Run ``block``; returns the exit status."""
    import math
    from dataclasses import replace

    from pipeline.block.adjust import BlockOptions
    from pipeline.block.assemble import block_of_records
    from pipeline.block.outputs import write_block
    from pipeline.catalogue.catalogue import load_catalogue
    from pipeline.geometry.dem import open_dem

    if not (0 < args.alpha < 1):
        raise InputError(None, f"--alpha must lie in (0, 1), got {args.alpha}")
    opt = BlockOptions()
    if args.regional_sigma_km is not None:
        if not (math.isfinite(args.regional_sigma_km) and args.regional_sigma_km >= 0):
            raise InputError(None, "--regional-sigma-km must be finite and >= 0, got "
                                   f"{args.regional_sigma_km}")
        opt = replace(opt, regional_sigma_xy_km=args.regional_sigma_km)
    dirs = [d for d in image_dirs(args.folders) if d.name != "block"]
    if len(dirs) < 2:
        raise InputError(args.folders[0], f"a block needs two or more image folders, found "
                                          f"{len(dirs)}")
    records, cat_path = read_records(dirs)
    if cat_path is None:
        raise InputError(args.folders[0], "no frame reached stage resect")
    dem = None if args.no_ties else open_dem(args.dem or run_dem(dirs[0]))
    outcome = block_of_records(records, load_catalogue(cat_path), dem, options=opt,
                               ties=not args.no_ties, alpha=args.alpha, source=cat_path)
    first = args.folders[0]
    out = args.out or ((first.parent if (first / "fix.json").is_file() else first) / "block")
    doc = write_block(out, outcome)
    for f in doc["frames"]:
        sig = f.get("position_sigma_km")
        extra = (f"sigma {max(sig):.3f} km, moved {f['moved_km']:.3f} km, {f['n_ties']} ties"
                 if f["status"] == "fixed" else f"{f['reason']}")
        print(f"{f['image_id']}: {f['status']} ({extra})")
    print(f"{out}: {doc['n_fixed']} of {doc['n_frames']} frames fixed jointly; "
          f"{doc.get('n_ties', 0)} tie points, {doc.get('n_shared_craters', 0)} shared craters; "
          "report.html")
    return 0
