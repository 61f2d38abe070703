"""The benchmark figures (scripts/make_bench_figures.py) draw from the committed results."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _module():
    spec = importlib.util.spec_from_file_location(
        "make_bench_figures", REPO / "scripts" / "make_bench_figures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_figures_from_the_committed_results(tmp_path):
    mod = _module()
    det = json.loads((REPO / "bench" / "results" / "detect.json").read_text())
    fix = json.loads((REPO / "bench" / "results" / "fix.json").read_text())
    for path in (mod.detect_figure(det, tmp_path / "d.png"),
                 mod.fix_figure(fix, tmp_path / "f.png")):
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_detect_figure_with_an_empty_bin(tmp_path):
    """A --quick run leaves bins without truth craters: recall null, drawn as a gap."""
    mod = _module()
    det = json.loads((REPO / "bench" / "results" / "detect.json").read_text())
    det["summary"]["lowsun"]["by_depth_ratio"][3].update(n_true=0, recall=None)
    det["summary"]["simulated"]["bins"][-1].update(n_true=0, recall=None, precision=None)
    data = mod.detect_figure(det, tmp_path / "d.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
