"""Fixtures of the end-to-end tests."""

from __future__ import annotations

import pytest

from pipeline.cli.main import main as cli


@pytest.fixture(scope="session")
def two_fixed_runs(tmp_path_factory, repo_root):
    """AS15-M-0297 as run by default (fixed) and 0298 with the 2 GSD sigma cap lifted (by
    default refused by 26-50 m, docs/real-frames.md): two overlapping real frames, fixed, in
    one output folder (through resect)."""
    out = tmp_path_factory.mktemp("runs")
    img = repo_root / "sample_images"
    assert cli(["run", str(img / "AS15-M-0297.png"), "--out", str(out), "--to", "resect",
                "--no-report", "--quiet"]) == 0
    assert cli(["run", str(img / "AS15-M-0298.png"), "--out", str(out), "--to", "resect",
                "--no-report", "--quiet", "--set", "resect.max_position_sigma_gsd=1000"]) == 0
    return out
