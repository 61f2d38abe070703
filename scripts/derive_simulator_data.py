"""Derive the simulator's albedo mosaics in data/albedo/ from ../shared/data/mosaics/.

    python scripts/derive_simulator_data.py

clementine_750nm.jpg is copied unchanged; wac_global_2560.jpg is the 5120 x 2560 WAC mosaic
reduced 2x by area averaging and written as JPEG quality 88 (OpenCV).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]
SRC = (REPO / ".." / "shared" / "data" / "mosaics").resolve()
OUT = REPO / "data" / "albedo"


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(SRC / "Clementine_albedo_simp750.jpg", OUT / "clementine_750nm.jpg")
    wac = cv2.imread(str(SRC / "wac_global.jpg"), cv2.IMREAD_GRAYSCALE)
    if wac is None:
        raise SystemExit(f"cannot read {SRC / 'wac_global.jpg'}")
    half = cv2.resize(wac, (wac.shape[1] // 2, wac.shape[0] // 2), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(OUT / "wac_global_2560.jpg"), half, [cv2.IMWRITE_JPEG_QUALITY, 88])
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
