"""``selenofix export-isis OUT... --cnet FILE``: the fixed images' identified craters as an
ISIS control network, for ``jigsaw``.

Every ``fixed`` image under the given folders (``OUT/<image_id>``, or ``OUT`` holding several)
contributes its resect inliers: one measure per crater, at the detected centre with the
rim-ellipse offset removed (``residuals.csv``), with the detection noise as its sigmas. A
crater seen in several images is one point with several measures: the network ties the
images together as well as to the catalogue. The point is the crater where the fix put it
(the catalogue centre raised to the rim plane), constrained by the catalogue's error model
(the resect configuration of the fix). Each image needs its ISIS serial number in the sidecar
(``source.isis_serial_number``, written by ``import-isis``). See ``docs/isis-import.md``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from pipeline.cli.commands._paths import output_file
from pipeline.core.errors import InputError
from pipeline.run.run_folders import checked_input, image_dirs, read_json, resect_dir

__all__ = ["register", "main", "collect_points"]


def register(add) -> None:
    """Register ``export-isis`` with the command line."""
    p = add(("export-isis",),
            help="write the fixed images' identified craters as an ISIS control network (PVL)")
    p.add_argument("folders", nargs="+", type=Path, metavar="OUT",
                   help="OUT/<image_id> folders of selenofix run, or OUT folders holding them")
    p.add_argument("--cnet", type=output_file, required=True,
                   help="the control network to write (.pvl)")
    p.add_argument("--scan", action="store_true",
                   help="measures in the full scan's pixels (the image's AlphaCube), for the "
                        "full-resolution cube, instead of the image's own")
    p.add_argument("--network-id", default="selenofix", help="NetworkId (default selenofix)")
    p.set_defaults(func=main)


def _residual_rows(path: Path) -> list[dict]:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise InputError(path, f"cannot read ({exc.strerror})") from None
    need = ("catalogue_id", "u_centre_px", "v_centre_px", "sigma_det_px")
    if rows and not all(k in rows[0] for k in need):
        raise InputError(path, f"needs the columns {', '.join(need)} (resect version 7: rerun "
                               "the image)")
    return rows


def collect_points(image_dirs: list[Path], *, scan: bool = False):
    """The network's points from the fixed images among ``image_dirs``.

    Returns
    -------
    points : list of pipeline.io.isis_cnet.ControlPoint
        One per catalogue crater, measures in the order of the images.
    used : list of str
        The image ids that contributed.
    skipped : list of (str, str)
        Image ids left out, and why.
    catalogue_path : Path
    """
    import numpy as np

    from pipeline.catalogue.catalogue import load_catalogue
    from pipeline.geometry.camera import camera_from_sidecar
    from pipeline.io.isis_cnet import ControlPoint, Measure
    from pipeline.io.sidecar import load_sidecar
    from pipeline.resect.noise import NoiseModel, catalogue_sigmas, rim_plane_points

    points: dict[str, ControlPoint] = {}
    used, skipped = [], []
    catalogues: dict[Path, object] = {}
    cat_path = cat_model = None
    for image_dir in image_dirs:
        fix = read_json(image_dir / "fix.json")
        image_id = str(fix.get("image_id", image_dir.name))
        if fix.get("status") != "fixed":
            skipped.append((image_id, fix.get("status", "no status")))
            continue
        rdir = resect_dir(image_dir, fix)
        manifest = read_json(rdir / "manifest.json")
        meta = checked_input(manifest, "meta", rdir / "manifest.json")
        path = checked_input(manifest, "catalogue", rdir / "manifest.json")
        if cat_path is not None and path.resolve() != cat_path.resolve():
            raise InputError(path, f"another catalogue than {cat_path} (one network, one "
                                   "catalogue)")
        cat_path = path
        if path not in catalogues:
            catalogues[path] = load_catalogue(path)
        cat = catalogues[path]
        side = load_sidecar(meta)
        serial = (side.extra.get("source") or {}).get("isis_serial_number")
        if not serial:
            raise InputError(meta, "no source.isis_serial_number (the ISIS serial number of "
                                   "the image's cube; selenofix import-isis writes it)")
        rows = _residual_rows(rdir / "residuals.csv")
        if not rows:
            skipped.append((image_id, "no inliers"))
            continue
        noise = NoiseModel.from_config(manifest["config"])
        model = {k: v for k, v in manifest["config"].items() if k.startswith("cat_")}
        if cat_model is None:
            cat_model = model
        elif model != cat_model:
            raise InputError(rdir / "manifest.json", "another catalogue error model than the "
                             "images before it (the points are where the fixes put them: one "
                             "network, one model)")
        ids = np.array([r["catalogue_id"] for r in rows], dtype=object)
        crow = cat.rows_of_ids(ids)
        if np.any(crow < 0):
            raise InputError(path, f"has no crater {ids[crow < 0][0]!r} of {image_id}")
        D = np.asarray(cat.column("diameter_km"), float)[crow]
        X = rim_plane_points(cat.xyz_km[crow], D, model=noise)
        s_xy, s_h = catalogue_sigmas(D, model=noise)
        up = X / np.linalg.norm(X, axis=1, keepdims=True)
        uv = np.array([[float(r["u_centre_px"]), float(r["v_centre_px"])] for r in rows])
        sig = np.array([float(r["sigma_det_px"]) for r in rows])
        if scan:
            camera = camera_from_sidecar(side.camera, path=meta)
            alpha = getattr(camera, "source", {}).get("alpha_cube")
            if alpha is None:
                raise InputError(meta, "--scan: the camera has no AlphaCube")
            from pipeline.geometry.apollo_metric import AlphaCube

            ac = AlphaCube.from_dict(alpha)
            sl = ac.beta_to_alpha_isis(uv)
            sig_s, sig_l = sig * ac.scale[0], sig * ac.scale[1]
        else:
            sl = uv + 0.5  # ISIS: the centre of the first pixel is (1, 1)
            sig_s = sig_l = sig
        stamp = manifest.get("finished_utc", "")[:19]
        for k, cid in enumerate(ids):
            if cid not in points:
                cov = (s_xy[k] ** 2 * (np.eye(3) - np.outer(up[k], up[k]))
                       + s_h[k] ** 2 * np.outer(up[k], up[k])) * 1e6
                points[cid] = ControlPoint(str(cid), X[k] * 1000.0, cov)
            points[cid].measures.append(Measure(str(serial), float(sl[k, 0]), float(sl[k, 1]),
                                                float(sig_s[k]), float(sig_l[k]), stamp))
        used.append(image_id)
    return list(points.values()), used, skipped, cat_path


def main(args: argparse.Namespace) -> int:
    """Run ``export-isis``; returns the exit status."""
    from pipeline import __version__
    from pipeline.io.atomic import atomic_write
    from pipeline.io.isis_cnet import control_network_pvl

    if not args.network_id or any(c in args.network_id for c in '"\n'):
        raise InputError(None, "--network-id must be a non-empty string without quotes")
    points, used, skipped, cat_path = collect_points(image_dirs(args.folders), scan=args.scan)
    if not points:
        why = "; ".join(f"{i}: {r}" for i, r in skipped) or "none"
        raise InputError(args.folders[0], f"no fixed image with identified craters ({why})")
    created = max(m.date_time for p in points for m in p.measures)
    try:
        text = control_network_pvl(
            points, network_id=args.network_id, created=created,
            chooser=f"selenofix {__version__}", source_file=cat_path.name,
            description=f"catalogue craters identified by selenofix in {len(used)} image(s)")
    except ValueError as exc:  # a value PVL cannot hold (a quote in an id, a non-finite number)
        raise InputError(args.cnet, str(exc)) from None
    with atomic_write(args.cnet) as fh:
        fh.write(text)
    n_meas = sum(len(p.measures) for p in points)
    n_tied = sum(len(p.measures) > 1 for p in points)
    print(f"{args.cnet}: {len(points)} points, {n_meas} measures, {n_tied} seen in more than "
          f"one image, from {len(used)} fixed image(s)"
          + (f"; left out: {', '.join(f'{i} ({r})' for i, r in skipped)}" if skipped else ""))
    return 0
