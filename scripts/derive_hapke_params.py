"""Derive data/photometry/hapke_wac.json: median ISIS HapkeLROC parameters per LROC WAC band.

Reads the ISIS WAC Hapke parameter cube (63 bands = 7 WAC bands x 9 parameters, 1x1 deg grid,
reduced) from ../shared/data/images/lro_wac/ and writes the median of each parameter over the
grid (ISIS special pixels ignored). Run from the repository root:

    python scripts/derive_hapke_params.py
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import rasterio

REPO = Path(__file__).resolve().parents[1]
SRC = (REPO / "../shared/data/images/lro_wac"
       / "1x1_70NS_7b_wbhs_albflt_grid_geirist_tcorrect.reduced.cub")
OUT = REPO / "data/photometry/hapke_wac.json"
NAMES = ("w", "b", "c", "bc0", "hc", "bs0", "hs", "theta_deg", "phi")
CENTRES = (321, 360, 415, 566, 604, 643, 689)


def main() -> None:
    with rasterio.open(SRC.resolve()) as src:
        cube = src.read().astype(float)
    cube[cube < -1e30] = np.nan
    bands = {}
    for k, centre in enumerate(CENTRES):
        block = cube[9 * k: 9 * (k + 1)]
        bands[str(centre)] = {n: round(float(np.nanmedian(block[j])), 5)
                              for j, n in enumerate(NAMES)}
    doc = {"source": SRC.name, "statistic": "median over the 1x1 deg grid (70S..70N)",
           "model": "ISIS HapkeLROC (Sato et al. 2014)", "bands": bands}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
