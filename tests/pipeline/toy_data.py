"""Small real inputs for the core tests: PNG images with valid sidecars."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.io.imageio import write_png

SIDECAR = {
    "schema": "selenofix.image/1",
    "image_id": "TOY-0001",
    "time_utc": "1971-07-31T01:25:02.243Z",
    "camera": {"model": "pinhole", "width": 64, "height": 48, "fx": 100.0, "fy": 100.0,
               "cx": 32.0, "cy": 24.0},
    "prior": {"frame": "MOON_ME", "position_km": [1850.0, 0.0, 0.0], "position_sigma_km": 5.0,
              "cam_from_world_rotation": [[0, 1, 0], [0, 0, -1], [-1, 0, 0]],
              "attitude_sigma_deg": 1.0},
    "sun": {"frame": "MOON_ME", "direction": [1, 0, 0]},
}


def make_archive(folder: Path, n: int, *, broken=()) -> list[Path]:

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        img = folder / f"IMG-{i:03d}.png"
        write_png(img, (np.random.default_rng(i).random((24, 32)) * 255).astype(np.uint8))
        doc = json.loads(json.dumps(SIDECAR))
        doc["image_id"] = img.stem
        doc["camera"].update(width=32, height=24, cx=16.0, cy=12.0)  # the image's size
        img.with_suffix(".json").write_text(json.dumps(doc))
        paths.append(img)
    for i in broken:
        paths[i].write_bytes(paths[i].read_bytes()[:60])
    return paths
