"""``selenofix simulate render|suite``: rendered orbital images with their sidecar and truth."""

from __future__ import annotations

import json
import sys

from pipeline.cli.commands._lazy import help_epilog
from pipeline.cli.commands._paths import output_folder
from pipeline.core.errors import InputError


def _settings(pairs) -> dict:
    """``key=value`` pairs (values parsed as YAML scalars) -> dict."""
    import yaml

    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise InputError(None, f"--set wants key=value, got {pair!r}")
        key, value = pair.split("=", 1)
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise InputError(None, f"--set {key}: unreadable value {value!r}") from None
    return out


def register(add) -> None:
    """Add ``simulate render`` and ``simulate suite`` to the command line."""
    p = add(("simulate", "render"), help="render one orbital image of the Moon with its "
            "selenofix.image/1 sidecar and a truth file")
    p.add_argument("--lat", type=float, required=True, help="boresight ground latitude, deg")
    p.add_argument("--lon", type=float, required=True, help="boresight ground east longitude")
    p.add_argument("--alt-km", type=float, required=True, help="camera altitude, km")
    p.add_argument("--off-nadir", type=float, default=0.0, help="tilt from nadir, deg")
    p.add_argument("--look-azimuth", type=float, default=0.0,
                   help="azimuth the tilted camera looks towards, deg from north (east +)")
    p.add_argument("--roll", type=float, default=0.0, help="image roll, deg (0: north up)")
    p.add_argument("--sun-elevation", type=float, default=30.0, help="deg, at the target")
    p.add_argument("--sun-azimuth", type=float, default=90.0, help="deg from north, east +")
    p.add_argument("--width", type=int, default=1024)
    p.add_argument("--height", type=int, default=1024)
    p.add_argument("--fov", type=float, default=50.0, help="horizontal field of view, deg")
    p.add_argument("--bits", type=int, choices=(8, 12, 16), default=8,
                   help="8: PNG; 12 or 16: 16-bit TIFF")
    p.add_argument("--photometry", choices=("lunar_lambert", "hapke", "lommel_seeliger"),
                   default="lunar_lambert")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--id", default="SIM-0000", help="image id (file stem)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="any pipeline.simulate.simulate.SimConfig field, e.g. --set fiducials=true")
    p.add_argument("--out", required=True, type=output_folder, help="output directory")
    p.set_defaults(func=main_render)

    q = add(("simulate", "suite"), help="render a reproducible suite of images defined in "
            "configs/suites.yaml")
    q.add_argument("name", help="suite name (those of configs/suites.yaml: below)")
    q.add_argument("--n", type=int, default=8, help="number of images")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--suites", default=None, metavar="FILE", help="suites YAML file")
    q.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a SimConfig field of the suite")
    q.add_argument("--out", required=True, type=output_folder, help="output directory")
    q.set_defaults(func=main_suite)
    help_epilog(q, _suites_text)


def _suites_text() -> str:
    """The suites of ``configs/suites.yaml``, one a line with the size of its images."""
    from pipeline.simulate import simulate as sim

    lines = ["suites (configs/suites.yaml; --suites FILE for others):"]
    for name, suite in sim.load_suites()["suites"].items():
        cfg = (suite.get("config") or {}) if isinstance(suite, dict) else {}
        size = f"{cfg['width']} x {cfg['height']} px" if "width" in cfg and "height" in cfg \
            else ""
        lines.append(f"  {name:<18} {size}".rstrip())
    return "\n".join(lines)


def main_render(args) -> int:
    """Render one image; print the written paths as JSON; return 0."""
    from pipeline.simulate import simulate as sim

    if abs(args.lat) > 90:
        raise InputError(None, f"--lat must be in [-90, 90], got {args.lat}")
    if args.width < 8 or args.height < 8:
        raise InputError(None, "--width and --height must be at least 8")
    cfg = sim.SimConfig.from_dict({"width": args.width, "height": args.height,
                                   "fov_deg": args.fov, "bits": args.bits,
                                   "photometry": args.photometry, **_settings(args.set)})
    scene = sim.Scene(lat_deg=args.lat, lon_deg=args.lon, alt_km=args.alt_km,
                      off_nadir_deg=args.off_nadir, look_azimuth_deg=args.look_azimuth,
                      roll_deg=args.roll, sun_elevation_deg=args.sun_elevation,
                      sun_azimuth_deg=args.sun_azimuth, seed=args.seed, image_id=args.id)
    r = sim.render_scene(scene, cfg)
    paths = sim.write_rendering(r, args.out)
    json.dump({k: str(v) for k, v in paths.items()} | {"timings_s": r.timings_s,
              "n_visible_craters": sum(c["visible"] for c in r.craters)}, sys.stdout)
    sys.stdout.write("\n")
    return 0


def main_suite(args) -> int:
    """Render a suite; print a one-line summary per image; return 0."""
    from pipeline.simulate import simulate as sim

    if args.n < 1:
        raise InputError(None, f"--n must be >= 1, got {args.n}")

    def progress(scenes):
        for s in scenes:
            yield s
            sys.stdout.write(f"{s.image_id}\n")
            sys.stdout.flush()

    sim.render_suite(args.name, n=args.n, seed=args.seed, out=args.out, path=args.suites,
                     overrides=_settings(args.set) or None, progress=progress)
    return 0
