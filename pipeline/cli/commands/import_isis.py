"""``selenofix import-isis CUBE``: write a ``selenofix.image/1`` sidecar from an ISIS3 cube.

The pose comes from the cube's SPICE tables (:func:`pipeline.io.isis.read_cube_geometry`), the
camera from its NaifKeywords and AlphaCube (:mod:`pipeline.geometry.apollo_metric`).
``--image`` names another rendering of the same exposure (e.g. the 1012 px full-frame PNG):
the camera is then rescaled through that rendering's own AlphaCube (the whole scan, resampled
uniformly).
``--perturb-km/--perturb-deg --seed`` turn the SPICE pose into a noisy prior (for tests and
samples) and ``--truth FILE`` keeps the unperturbed pose beside it.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from pipeline.cli.commands._paths import output_file
from pipeline.core.errors import InputError

__all__ = ["register", "main", "build_sidecar", "perturb_pose"]


def register(add) -> None:
    """Register ``import-isis`` with the command line."""
    p = add(("import-isis",), help="write an image sidecar from an ISIS3 cube's SPICE tables")
    p.add_argument("cube", type=Path, help="spiceinit-ed ISIS3 cube (.cub)")
    p.add_argument("--image", type=Path, default=None,
                   help="another rendering of the whole scan (e.g. the full-frame PNG); the "
                        "sidecar then describes that image")
    p.add_argument("--image-id", default=None, help="image_id (default: from the image name)")
    p.add_argument("--out", type=output_file, default=None,
                   help="sidecar file (default: IMAGE.json beside --image, else CUBE.json)")
    p.add_argument("--position-sigma-km", type=float, default=2.0,
                   help="1-sigma of the prior position, km (default 2)")
    p.add_argument("--attitude-sigma-deg", type=float, default=0.6,
                   help="1-sigma of the prior attitude, deg (default 0.6)")
    p.add_argument("--perturb-km", type=float, default=0.0,
                   help="displace the prior position by this many km (random direction)")
    p.add_argument("--perturb-deg", type=float, default=0.0,
                   help="rotate the prior attitude by this angle, deg (random axis)")
    p.add_argument("--seed", type=int, default=0, help="seed of the perturbation")
    p.add_argument("--truth", type=Path, default=None,
                   help="also write the unperturbed SPICE pose to this JSON file")
    p.set_defaults(func=main)


def perturb_pose(pose, *, distance_km: float, angle_deg: float, seed: int):
    """Displace a pose by exactly ``distance_km`` and rotate it by exactly ``angle_deg``.

    Directions (of the displacement, of the rotation axis) are uniform on the sphere, drawn
    from ``numpy.random.default_rng(seed)``.

    Returns
    -------
    Pose
    """
    import numpy as np
    from scipy.spatial.transform import Rotation

    from pipeline.geometry.camera import Pose

    rng = np.random.default_rng(seed)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dR = Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix()
    return Pose.from_center(dR @ pose.R, pose.center_km + distance_km * d)


def build_sidecar(geo, *, camera, image_id: str, pose=None, position_sigma_km: float = 2.0,
                  attitude_sigma_deg: float = 0.6, extra: dict | None = None) -> dict:
    """The sidecar document for one exposure.

    Parameters
    ----------
    geo : pipeline.io.isis.CubeGeometry
    camera : ApolloMetricCamera
        The camera of the rendering the sidecar describes.
    image_id : str
    pose : Pose, optional
        The prior (default the SPICE pose of ``geo``).
    position_sigma_km, attitude_sigma_deg : float
        Prior uncertainties.
    extra : dict, optional
        More top-level keys (kept by the sidecar reader).
    """
    pose = geo.pose if pose is None else pose
    time = geo.time_utc if geo.time_utc.endswith("Z") else geo.time_utc + "Z"
    doc = {
        "schema": "selenofix.image/1",
        "image_id": image_id,
        "time_utc": time,
        "camera": camera.to_dict(),
        "prior": {"frame": "MOON_ME", "position_km": pose.center_km.tolist(),
                  "position_sigma_km": float(position_sigma_km),
                  "cam_from_world_rotation": pose.R.tolist(),
                  "attitude_sigma_deg": float(attitude_sigma_deg)},
        "sun": {"frame": "MOON_ME", "direction": geo.sun_direction_me.tolist()},
    }
    doc.update(extra or {})
    return doc


def _image_size(path: Path) -> tuple[int, int]:
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    if not path.is_file():
        raise InputError(path, "image not found")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            ds = rasterio.open(path)
        with ds:
            return int(ds.width), int(ds.height)
    except Exception as exc:
        raise InputError(path, f"cannot read the image size ({type(exc).__name__})") from None


def main(args: argparse.Namespace) -> int:
    """Run ``import-isis``; returns the exit status."""
    from pipeline.io.isis import read_cube_geometry
    from pipeline.io.sidecar import write_json_atomic, write_sidecar

    for name in ("position_sigma_km", "attitude_sigma_deg"):
        if not getattr(args, name) > 0:
            raise InputError(None, f"--{name.replace('_', '-')} must be positive")
    for name in ("perturb_km", "perturb_deg"):
        if not 0 <= getattr(args, name) < math.inf:
            raise InputError(None, f"--{name.replace('_', '-')} must be a finite number >= 0, "
                                   f"got {getattr(args, name)}")
    from pipeline.io.isis import (
        LINESCAN_INSTRUMENTS,
        PUSHFRAME_INSTRUMENTS,
        instrument_id,
        read_label,
    )

    instrument = instrument_id(read_label(args.cube))
    if instrument in LINESCAN_INSTRUMENTS:
        return _main_linescan(args)
    if instrument in PUSHFRAME_INSTRUMENTS:
        raise InputError(args.cube, f"{instrument} is a push-frame camera: its model reads the "
                                    "cube (read_pushframe_camera), but a strip of framelets is "
                                    "no frame image, so import-isis writes no sidecar for it")
    geo = read_cube_geometry(args.cube)
    if geo.sun_direction_me is None:
        raise InputError(args.cube, "cube has no SunPosition table")
    if args.image is not None:
        w, h = _image_size(args.image)
        camera = geo.camera(width=w, height=h)
        image_id = args.image_id or args.image.stem.removesuffix("_SML")
        out = args.out or args.image.with_suffix(".json")
        rendering = {"image": args.image.name, "rendering": "full scan resampled uniformly",
                     "alpha_cube": camera.source["alpha_cube"]}
    else:
        camera = geo.camera()
        image_id = args.image_id or args.cube.stem
        out = args.out or args.cube.with_suffix(".json")
        rendering = {"image": args.cube.name, "rendering": "the cube itself",
                     "alpha_cube": camera.source["alpha_cube"]}
        print(f"note: the sidecar describes the cube's own {camera.width} x {camera.height} "
              "px; when the cube is a crop or a reduction of the frame (a few catalogue "
              "craters inside), pass the whole frame's image with --image", file=sys.stderr)
    truth = geo.pose
    prior = truth
    if args.perturb_km or args.perturb_deg:
        prior = perturb_pose(truth, distance_km=args.perturb_km, angle_deg=args.perturb_deg,
                             seed=args.seed)
    source = {"isis_cube": args.cube.name, "et_tdb_s": geo.et,
              "isis_serial_number": geo.source.get("serial_number"), **rendering,
              "pose_source": "ISIS SPICE tables (InstrumentPointing, InstrumentPosition, "
                             "BodyRotation), selenofix import-isis",
              "perturbation": {"km": args.perturb_km, "deg": args.perturb_deg,
                               "seed": args.seed} if prior is not truth else None}
    doc = build_sidecar(geo, camera=camera, image_id=image_id, pose=prior,
                        position_sigma_km=args.position_sigma_km,
                        attitude_sigma_deg=args.attitude_sigma_deg,
                        extra={"source": source})
    write_sidecar(out, doc)
    if args.truth is not None:
        write_json_atomic(args.truth, {"schema": "selenofix.truth/1", "image_id": image_id,
                                       "frame": "MOON_ME", **truth.to_dict(),
                                       "source": source})
    print(out)
    return 0


def _main_linescan(args: argparse.Namespace) -> int:
    """``import-isis`` of a line-scan cube (LRO NAC): the image and its frame stand-in.

    The sidecar describes a TIFF of the cube's pixels written beside it (``OUT.tif``), with
    the samples reversed when the strip is the mirror image of a frame camera's (the NAC-L),
    and the frame camera that stands in for the strip on the sphere
    (:meth:`pipeline.geometry.linescan.LineScanCamera.local_frame_camera`); the line-scan
    model itself and the stand-in's residual are kept in ``source.linescan``.
    """
    from types import SimpleNamespace

    import numpy as np

    from pipeline.io.imageio import read_image, write_tiff
    from pipeline.io.isis import isis_time_string, read_label, read_linescan_camera
    from pipeline.io.sidecar import check_sidecar, write_json_atomic, write_sidecar

    if args.image is not None:
        raise InputError(args.image, "--image names another rendering of an Apollo Metric "
                                     "scan; for a line-scan cube import-isis writes the image")
    cam = read_linescan_camera(args.cube)
    if cam.sun is None:
        raise InputError(args.cube, "cube has no SunPosition table")
    try:
        frame_cam, truth, mirrored, residual = cam.local_frame_camera()
    except ValueError as exc:
        raise InputError(args.cube, str(exc)) from None
    pixels = read_image(args.cube)[0]
    data = np.ma.filled(np.ma.asarray(pixels, dtype=np.float32), np.nan)
    if mirrored:
        data = data[:, ::-1]
    image_id = args.image_id or args.cube.stem
    out = args.out or args.cube.with_suffix(".json")
    image = out.with_suffix(".tif")
    v_mid = 0.5 * cam.height
    sun = cam.sun_me(cam.dt_of_line([v_mid]))[0]
    start = read_label(args.cube)["IsisCube"]["Instrument"]["StartTime"]
    prior = truth
    if args.perturb_km or args.perturb_deg:
        prior = perturb_pose(truth, distance_km=args.perturb_km, angle_deg=args.perturb_deg,
                             seed=args.seed)
    ok = residual[np.isfinite(residual)]
    source = {"isis_cube": args.cube.name, "et_tdb_s": float(cam.et_of_line([v_mid])[0]),
              "isis_serial_number": None, "image": image.name,
              "rendering": ("the cube's pixels, samples reversed (the strip is the mirror "
                            "image of a frame camera's)" if mirrored else "the cube's pixels"),
              "linescan": {**cam.to_dict(), "frame_line": v_mid, "mirrored": mirrored,
                           "stand_in_rms_px": float(np.sqrt(np.mean(ok**2))),
                           "stand_in_max_px": float(ok.max())},
              "pose_source": "ISIS SPICE tables (InstrumentPointing, InstrumentPosition, "
                             "BodyRotation) at the middle line, selenofix import-isis",
              "perturbation": {"km": args.perturb_km, "deg": args.perturb_deg,
                               "seed": args.seed} if prior is not truth else None}
    geo = SimpleNamespace(time_utc=isis_time_string(start),
                          sun_direction_me=sun / np.linalg.norm(sun))
    doc = build_sidecar(geo, camera=frame_cam, image_id=image_id, pose=prior,
                        position_sigma_km=args.position_sigma_km,
                        attitude_sigma_deg=args.attitude_sigma_deg, extra={"source": source})
    check_sidecar(doc, out)
    write_tiff(image, data, nodata=float("nan"))
    write_sidecar(out, doc)
    if args.truth is not None:
        write_json_atomic(args.truth, {"schema": "selenofix.truth/1", "image_id": image_id,
                                       "frame": "MOON_ME", **truth.to_dict(),
                                       "source": source})
    print(out)
    return 0
