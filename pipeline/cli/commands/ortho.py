"""``selenofix ortho OUT...``: each fixed image orthorectified onto the DEM with its fix, as a
GeoTIFF in a lunar equirectangular CRS (``OUT/<image_id>/ortho.tif``).

The map is :mod:`pipeline.geometry.ortho`'s: cells of ``--cell-m`` metres (default the fix's
nadir GSD) over the footprint, each cell's ground point (the DEM's height, bilinear)
projected through the sidecar's camera model at the fix's pose and sampled from the raw image.
Open it in QGIS over a lunar basemap to see the fix; two frames of a strip should line up in
their overlap.
See ``docs/outputs.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.core.errors import InputError
from pipeline.run.run_folders import checked_input, image_dirs, read_json, resect_dir, run_dem

__all__ = ["register", "main", "ortho_of"]


def register(add) -> None:
    """Register ``ortho`` with the command line."""
    p = add(("ortho",), help="orthorectify each fixed image onto the DEM: OUT/<image_id>/"
                             "ortho.tif, a GeoTIFF in a lunar equirectangular CRS")
    p.add_argument("folders", nargs="+", type=Path, metavar="OUT",
                   help="OUT/<image_id> folders of selenofix run, or OUT folders holding them")
    p.add_argument("--cell-m", type=float, default=None,
                   help="map cell size, m (default: the fix's nadir GSD)")
    p.add_argument("--dem", type=Path, default=None,
                   help="DEM for the heights (default: the run's, dem.path of its config)")
    p.add_argument("--sphere", action="store_true",
                   help="the Moon's sphere (body.radius_km) instead of a DEM")
    p.set_defaults(func=main)



def ortho_of(image_dir: Path, *, cell_m: float | None = None, dem: Path | None = None,
             sphere: bool = False):
    """The ortho of one fixed image: (array, MapGrid, tags), or why not.

    Returns
    -------
    tuple or str
        ``(ortho float32 (rows, cols), grid, tags dict)``; a string (why not) for an image
        that is not fixed.
    """
    import numpy as np

    from pipeline.core.config import R_MOON_KM
    from pipeline.geometry.camera import Pose, camera_from_sidecar
    from pipeline.geometry.dem import open_dem
    from pipeline.geometry.ortho import map_grid_for, orthorectify
    from pipeline.io.imageio import read_image
    from pipeline.io.sidecar import load_sidecar
    from pipeline.run.runner import check_image_size

    fix = read_json(image_dir / "fix.json")
    if fix.get("status") != "fixed":
        return f"{fix.get('status', 'no status')}: {fix.get('reason', '')}".rstrip(": ")
    rdir = resect_dir(image_dir, fix)
    manifest = read_json(rdir / "manifest.json")
    meta = checked_input(manifest, "meta", rdir / "manifest.json")
    side = load_sidecar(meta)
    camera = camera_from_sidecar(side.camera, path=meta)
    run = read_json(image_dir / "run.json")
    image_path = Path(run["image"])
    image, _ = read_image(image_path)
    check_image_size(image.shape[:2], side, image_path)
    pose = Pose.from_dict(fix, path=image_dir / "fix.json")
    cell = float(cell_m) if cell_m is not None else float(fix["gsd_nadir_km"]) * 1000.0
    if not cell > 0:
        raise InputError(None, f"--cell-m must be positive, got {cell}")
    try:
        grid = map_grid_for(camera, pose, cell_m=cell)
    except ValueError as exc:
        raise InputError(image_dir / "fix.json", str(exc)) from None
    if grid.shape[0] * grid.shape[1] > 25e6:
        raise InputError(None, f"{image_dir.name}: a {grid.shape[1]} x {grid.shape[0]} map; "
                               "give a larger --cell-m")
    height = None
    dem_path = None
    if not sphere:
        dem_path = dem if dem is not None else run_dem(image_dir)
        height = open_dem(dem_path).height_km
    img = image.astype(np.float32)
    if img.ndim == 3:
        img = img.mean(axis=2)
    ortho = orthorectify(img, camera, pose, grid, height_km=height)
    tags = {"image_id": str(fix.get("image_id", image_dir.name)), "image": str(image_path),
            "fix": str(rdir / "fix.json"), "frame": "MOON_ME",
            "heights": str(dem_path) if dem_path else f"sphere {R_MOON_KM} km",
            "software": "selenofix ortho"}
    return ortho, grid, tags


def main(args: argparse.Namespace) -> int:
    """Run ``ortho``; returns the exit status."""
    import numpy as np
    from rasterio.transform import Affine

    from pipeline.geometry.ortho import crs_of
    from pipeline.io.imageio import write_tiff

    if args.sphere and args.dem is not None:
        raise InputError(None, "--sphere and --dem exclude each other")
    done = 0
    for image_dir in image_dirs(args.folders):
        res = ortho_of(image_dir, cell_m=args.cell_m, dem=args.dem, sphere=args.sphere)
        if isinstance(res, str):
            print(f"{image_dir.name}: skipped ({res})")
            continue
        ortho, grid, tags = res
        out = image_dir / "ortho.tif"
        write_tiff(out, ortho, profile={"crs": crs_of(grid), "transform": Affine(*grid.transform)},
                   nodata=float("nan"), tags=tags)
        valid = float(np.isfinite(ortho).mean())
        print(f"{out}: {grid.shape[1]} x {grid.shape[0]} cells of {grid.cell_m:.1f} m, "
              f"{valid:.0%} covered")
        done += 1
    if not done:
        raise InputError(args.folders[0], "no fixed image to orthorectify")
    return 0
