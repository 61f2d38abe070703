"""Figure for docs/real-frames.md: AS15-M-0297 against the WAC drape, at SPICE and registered.

Red: the band-passed frame; cyan: the band-passed WAC drape (LOLA, the frame's camera model),
on the frame's north-west quarter (its largest craters), 2x. Where the two agree the craters
are grey; at the SPICE pose they show red and cyan fringes, at the registered pose
(``sample_images/AS15-M-0297.wac_reference.json``) far fewer. Needs
``../shared/data/mosaics/wac_global.jpg`` (else the project's copy).

    python scripts/make_real_reference_figure.py   # -> docs/img/real_reference_0297.png
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.evaluate.mosaic_registration import render_mosaic_drape  # noqa: E402
from pipeline.geometry.apollo_metric import AlphaCube  # noqa: E402
from pipeline.geometry.camera import Pose, camera_from_sidecar  # noqa: E402
from pipeline.geometry.ortho import band_pass  # noqa: E402
from pipeline.io.imageio import read_image  # noqa: E402
from pipeline.simulate import simulate as sim  # noqa: E402

IID = "AS15-M-0297"
N_PX = 506  # the grid of bench/bench_real_reference.py


def to8(a):
    lo, hi = np.percentile(a, [1, 99])
    return np.clip((a - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8)


def main() -> int:
    side = json.loads((REPO / "sample_images" / f"{IID}.json").read_text())
    cam = camera_from_sidecar(side["camera"]).for_rendering(AlphaCube.full_frame(N_PX, N_PX))
    sun = np.array(side["sun"]["direction"])
    mosaic = "wac_full" if sim.ALBEDO_FILES["wac_full"].exists() else "wac"
    frame, _ = read_image(REPO / "sample_images" / f"{IID}.png")
    frame = cv2.resize(np.asarray(frame, np.float32), (N_PX, N_PX), interpolation=cv2.INTER_AREA)
    f8 = to8(band_pass(frame, sigma_lo_px=1.0, sigma_hi_px=10.0))
    panels = []
    for name in ("truth", "wac_reference"):
        t = json.loads((REPO / "sample_images" / f"{IID}.{name}.json").read_text())
        pose = Pose.from_center(np.array(t["cam_from_world_rotation"]), np.array(t["position_km"]))
        d8 = to8(band_pass(render_mosaic_drape(cam, pose, sun, mosaic=mosaic), sigma_lo_px=1.0,
                                     sigma_hi_px=10.0))
        y0, x0, n = 30, 30, 220
        rgb = np.dstack([d8, d8, f8])[y0:y0 + n, x0:x0 + n]  # BGR: frame red, drape cyan
        col = cv2.resize(rgb, (2 * n, 2 * n), interpolation=cv2.INTER_CUBIC)
        label = "SPICE pose" if name == "truth" else "WAC-registered pose"
        cv2.putText(col, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
        panels.append(col)
    gap = np.full((panels[0].shape[0], 6, 3), 255, np.uint8)
    out = REPO / "docs" / "img" / "real_reference_0297.png"
    cv2.imwrite(str(out), np.hstack([panels[0], gap, panels[1]]), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
