"""Fixtures for the core tests: a small real image with a valid sidecar."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.imageio import write_png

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


@pytest.fixture()
def toy_image(tmp_path: Path) -> Path:
    """A 64x48 PNG with a sidecar ``TOY-0001.json`` beside it."""
    rng = np.random.default_rng(0)
    img = (rng.random((48, 64)) * 255).astype(np.uint8)
    path = tmp_path / "in" / "TOY-0001.png"
    write_png(path, img)
    (path.with_suffix(".json")).write_text(json.dumps(SIDECAR))
    return path
