"""Fixtures for the core tests: a small real image with a valid sidecar."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.io.imageio import write_png
from tests.pipeline.toy_data import SIDECAR

__all__ = ["SIDECAR"]

@pytest.fixture()
def toy_image(tmp_path: Path) -> Path:
    """A 64x48 PNG with a sidecar ``TOY-0001.json`` beside it."""
    rng = np.random.default_rng(0)
    img = (rng.random((48, 64)) * 255).astype(np.uint8)
    path = tmp_path / "in" / "TOY-0001.png"
    write_png(path, img)
    (path.with_suffix(".json")).write_text(json.dumps(SIDECAR))
    return path
