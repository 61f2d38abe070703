"""Derive ``data/isis/`` (ISIS test inputs for a fresh clone) from ``../shared/data``.

* ``AS15-M-0297_crop.cub``, ``AS15-M-0298_crop.cub``: the spiceinit-ed Apollo 15 Metric crop
  cubes, copied unchanged (so ``import-isis`` and the pose reader are tested without the
  shared data);
* ``geometry_summary.json``: the digest of those cubes' tables, copied unchanged;
* ``apollo_network/``: the ISIS control network ``apolloNet.pvl`` reduced to one CSV row per
  measure (``point_id, serial, sample, line, x_km, y_km, z_km``: ISIS 1-based pixels, adjusted
  ground point in the body frame), the seven ``Sub4-*.isd`` CSM ISDs unchanged, and
  ``images.json`` (per image: serial number, StartTime and AlphaCube from its ISIS label).

Usage: ``python scripts/derive_isis_data.py [--shared ../shared/data]``.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.io.isis import isis_time_string, read_control_network, read_label  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=REPO / ".." / "shared" / "data")
    args = ap.parse_args(argv)
    shared = args.shared.resolve()
    out = REPO / "data" / "isis"
    net_out = out / "apollo_network"
    net_out.mkdir(parents=True, exist_ok=True)
    src = shared / "images" / "apollo15_metric"
    for n in (297, 298):
        shutil.copyfile(src / f"AS15-M-0{n}_crop.cub", out / f"AS15-M-0{n}_crop.cub")
    shutil.copyfile(src / "geometry_summary.json", out / "geometry_summary.json")

    net_dir = shared / "isis_apollo_network"
    images = {}
    for isd in sorted(net_dir.glob("Sub4-*.isd")):
        shutil.copyfile(isd, net_out / isd.name)
        label = read_label(isd.with_suffix(".pvl"))
        cube = label["IsisCube"]
        start = isis_time_string(cube["Instrument"]["StartTime"])
        images[isd.name] = {"serial": f"APOLLO15/METRIC/{start}", "start_time": start,
                            "alpha_cube": {k: (float(v) if isinstance(v, float) else int(v))
                                           for k, v in cube["AlphaCube"].items()}}
    (net_out / "images.json").write_text(json.dumps(images, indent=1) + "\n")
    points = read_control_network(net_dir / "apolloNet.pvl")
    with open(net_out / "measures.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["point_id", "serial", "sample", "line", "x_km", "y_km", "z_km"])
        for p in points:
            if p["adjusted_xyz_km"] is None or p["ignore"]:
                continue
            x, y, z = (f"{v:.7f}" for v in p["adjusted_xyz_km"])
            for m in p["measures"]:
                if not m["ignore"]:
                    w.writerow([p["id"], m["serial"], f"{m['sample']:.4f}", f"{m['line']:.4f}",
                                x, y, z])
    print(f"{len(points)} control points, {len(images)} ISDs -> {net_out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
