"""The sample frame's stage files against those the pipeline wrote before its restructure.

``tests/data/golden/AS15-M-0297/`` holds craters.csv, matches.csv, residuals.csv,
heights.csv, octants.csv and fix.json of ``selenofix run sample_images/AS15-M-0297.png`` at
commit 1b4698f (the flat layout). A change of the code's layout must leave every number as it
was (to 1e-9); a change of the science bumps a stage's version and rewrites these files, with
the reason in its commit.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from pipeline.cli.main import main as cli

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden" / "AS15-M-0297"
#: fix.json keys that are not results: timings and the record of what produced it
NOT_RESULTS = {"time_s", "config", "stages"}
STAGE_FILES = {"craters.csv": "02_detect", "matches.csv": "03_identify",
               "residuals.csv": "04_resect", "heights.csv": "05_heights",
               "octants.csv": "05_heights"}


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory, repo_root):
    out = tmp_path_factory.mktemp("golden")
    assert cli(["run", str(repo_root / "sample_images" / "AS15-M-0297.png"), "--out", str(out),
                "--no-report", "--quiet"]) == 0
    return out / "AS15-M-0297"


def _same(a, b, where: str) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict), where
        for k in a:
            if k not in NOT_RESULTS:
                assert k in b, f"{where}.{k} missing"
                _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{where}: length"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, bool) or a is None or isinstance(a, str):
        assert a == b, f"{where}: {a!r} != {b!r}"
    else:
        assert math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-9), \
            f"{where}: {a} != {b}"


def _cell(text: str):
    try:
        return float(text)
    except ValueError:
        return text


@pytest.mark.parametrize("name", sorted(STAGE_FILES))
def test_stage_file_as_before(sample_run, name):
    got_path = next((sample_run / STAGE_FILES[name]).glob(f"v*/{name}"))
    rows = [list(csv.reader(open(p, newline=""))) for p in (GOLDEN / name, got_path)]
    want, got = rows
    assert got[0][: len(want[0])] == want[0], f"{name}: header"
    assert len(got) == len(want), f"{name}: {len(got) - 1} rows, was {len(want) - 1}"
    for i, (w, g) in enumerate(zip(want[1:], got[1:], strict=True), start=1):
        for j, col in enumerate(want[0]):
            a, b = _cell(w[j]), _cell(g[j])
            if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
                assert math.isnan(b), f"{name} row {i} {col}"
            else:
                _same(a, b, f"{name} row {i} {col}")


def test_fix_as_before(sample_run):
    want = json.loads((GOLDEN / "fix.json").read_text())
    got = json.loads((sample_run / "fix.json").read_text())
    _same(want, got, "fix")
