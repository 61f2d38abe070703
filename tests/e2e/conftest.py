"""Fixtures of the end-to-end tests."""

from __future__ import annotations

import pytest

from pipeline.cli.main import main as cli


@pytest.fixture(scope="session")
def two_fixed_runs(tmp_path_factory, repo_root):
    """AS15-M-0297 and 0298 as run by default: two overlapping real frames, fixed, in one
    output folder (through resect)."""
    out = tmp_path_factory.mktemp("runs")
    img = repo_root / "sample_images"
    assert cli(["run", str(img / "AS15-M-0297.png"), "--out", str(out), "--to", "resect",
                "--no-report", "--quiet"]) == 0
    assert cli(["run", str(img / "AS15-M-0298.png"), "--out", str(out), "--to", "resect",
                "--no-report", "--quiet"]) == 0
    return out
