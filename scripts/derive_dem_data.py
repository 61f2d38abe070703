"""Copy the project's default DEM (LOLA LDEM_4, PDS3) from the shared reference data.

Usage::

    python scripts/derive_dem_data.py [--shared ../shared/data] [--out data/dem]

LDEM_4 is small (2 MB) and real: it is copied unchanged (label and image), then opened with
:func:`pipeline.geometry.dem.open_dem` and checked against the numbers of the shared PROVENANCE
(maximum 10.504 km at 5.375N 201.375E, area-weighted mean radius 1737.152 km).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.geometry.dem import open_dem  # noqa: E402

FILES = ("LDEM_4.LBL", "LDEM_4.IMG")


def main(argv=None) -> int:
    """Copy LDEM_4 into ``data/dem`` and check it; return the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=REPO / ".." / "shared" / "data")
    ap.add_argument("--out", type=Path, default=REPO / "data" / "dem")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        shutil.copyfile(args.shared / "dem" / name, args.out / name)
    dem = open_dem(args.out / "LDEM_4.LBL")
    lat, lon, z = dem.grid()
    i, j = np.unravel_index(np.nanargmax(z), z.shape)
    w = np.cos(np.radians(lat))[:, None] * np.ones_like(z)
    mean_r = 1737.4 + np.nansum(w * z) / np.nansum(w)
    print(f"LDEM_4: sha256 {dem.digest}")
    print(f"  max {z[i, j]:.4f} km at {lat[i]:.3f}N {lon[j] % 360:.3f}E")
    print(f"  area-weighted mean radius {mean_r:.4f} km")
    ok = abs(z[i, j] - 10.504) < 1e-6 and abs(lat[i] - 5.375) < 1e-9
    ok = ok and abs(mean_r - 1737.152) < 0.01
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
