"""``selenofix sidecar KERNEL... --instrument NAME --time UTC``: a sidecar from SPICE kernels.

The camera comes from the instrument kernel (focal length, pixel pitch, CCD size,
boresight), the pose from the SPK and CK through the FK's frames, the Sun from the SPK, all
in MOON_ME (:mod:`pipeline.io.spice`); the kernels' pose is the prior that the fix improves
on, with the sigmas given. ``--image`` names the image it describes: its size must be the
IK's CCD size, and the sidecar goes beside it (``IMAGE.json``). See
``docs/your-own-images.md``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from pipeline.cli.commands._paths import output_file
from pipeline.core.errors import InputError

__all__ = ["register", "main"]

#: Default 1-sigma of the prior: reconstructed SPICE of orbiters is good to tens of metres
#: and a few hundredths of a degree, that of the Apollo era to a kilometre or two.
POSITION_SIGMA_KM = 2.0
ATTITUDE_SIGMA_DEG = 0.6


def register(add) -> None:
    """Register ``sidecar`` with the command line."""
    p = add(("sidecar",), help="write an image sidecar from SPICE kernels (a metakernel or "
                               "a kernel list), an instrument and a UTC time")
    p.add_argument("kernels", nargs="+", type=Path, metavar="KERNEL",
                   help="a metakernel (.tm) or kernels (LSK, SCLK, FK, IK, SPK, CK, PCK)")
    p.add_argument("--instrument", required=True,
                   help="the camera's NAIF name (e.g. LRO_LROCNACL) or code (e.g. -85600)")
    p.add_argument("--time", dest="time_utc", required=True, metavar="UTC",
                   help="UTC of the exposure, e.g. 2009-08-01T12:00:00.000Z")
    p.add_argument("--image", type=Path, default=None,
                   help="the image the sidecar describes (its size is checked against the IK)")
    p.add_argument("--image-id", default=None, help="image_id (default: the image's name)")
    p.add_argument("--out", type=output_file, default=None,
                   help="sidecar file (default: IMAGE.json beside --image, else ID.json)")
    p.add_argument("--position-sigma-km", type=float, default=POSITION_SIGMA_KM,
                   help=f"1-sigma of the prior position, km (default {POSITION_SIGMA_KM:g})")
    p.add_argument("--attitude-sigma-deg", type=float, default=ATTITUDE_SIGMA_DEG,
                   help=f"1-sigma of the prior attitude, deg (default {ATTITUDE_SIGMA_DEG:g})")
    p.add_argument("--first-pixel", type=float, default=1.0, choices=(0.0, 1.0),
                   help="the IK's number of the first pixel's centre: 1 (ISIS and most NAIF "
                        "IKs, default) or 0")
    p.add_argument("--observer", default=None,
                   help="body whose SPK gives the camera's position (default: the "
                        "instrument's spacecraft, its code // 1000)")
    p.set_defaults(func=main)


def _image_size(path: Path) -> tuple[int, int]:
    from pipeline.io.imageio import read_image

    if not path.is_file():
        raise InputError(path, "image not found")
    pixels = read_image(path)[0]
    return int(pixels.shape[-1]), int(pixels.shape[-2])


def main(args: argparse.Namespace) -> int:
    """Run ``sidecar``; returns the exit status."""
    from pipeline.io.sidecar import write_sidecar
    from pipeline.io.spice import sidecar_from_geometry, spice_geometry

    for name in ("position_sigma_km", "attitude_sigma_deg"):
        value = getattr(args, name)
        if not (value > 0 and math.isfinite(value)):
            raise InputError(None, f"--{name.replace('_', '-')} must be a positive number, "
                                   f"got {value}")
    if args.image is None and args.image_id is None:
        raise InputError(None, "give --image (the image the sidecar describes) or --image-id")
    size = _image_size(args.image) if args.image is not None else None
    geo = spice_geometry(args.kernels, instrument=args.instrument, time_utc=args.time_utc,
                         first_pixel=args.first_pixel, observer=args.observer)
    cam = geo.camera
    if size is not None and size != (cam["width"], cam["height"]):
        raise InputError(args.image, f"is {size[0]} x {size[1]} px, the IK's CCD "
                                     f"{cam['width']} x {cam['height']} px: give the image "
                                     "as the instrument took it")
    image_id = args.image_id or args.image.stem
    if args.out is not None:
        out = args.out
    elif args.image is not None:
        out = args.image.with_suffix(".json")
    else:
        out = Path(f"{image_id}.json")
    extra = {"image": args.image.name} if args.image is not None else {}
    doc = sidecar_from_geometry(geo, image_id=image_id,
                                position_sigma_km=args.position_sigma_km,
                                attitude_sigma_deg=args.attitude_sigma_deg)
    doc["source"].update(extra)
    write_sidecar(out, doc)
    print(out)
    return 0
