"""Fixtures of the robustness tests: batch workers find the toy stages of tests/pipeline."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

TOY_DIR = Path(__file__).resolve().parents[1] / "pipeline"


@pytest.fixture()
def toy_workers(monkeypatch):
    """Put ``tests/pipeline`` on the workers' PYTHONPATH (``toy_stages:TOY_STAGES``)."""
    monkeypatch.syspath_prepend(str(TOY_DIR))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TOY_DIR),
                                                      os.environ.get("PYTHONPATH", "")]))
    return "toy_stages:TOY_STAGES"
