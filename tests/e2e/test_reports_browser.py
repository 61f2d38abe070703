"""The HTML reports open in headless Chromium, render, and log no console errors."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "pipeline"))

from toy_data import make_archive  # noqa: E402

from pipeline.run.batch import run_batch  # noqa: E402

STAGES = "toy_stages:TOY_STAGES"

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-logging=stderr", "--v=0"]


def chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", *args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (CI installs it: "
                    "apt-get install chromium)")
def test_batch_and_image_reports_render(tmp_path, monkeypatch):
    here = Path(__file__).resolve().parents[1] / "pipeline"
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(here), os.environ.get("PYTHONPATH",
                                                                                "")]))
    images = make_archive(tmp_path / "in", 3, broken=(1,))
    out = tmp_path / "out"
    run_batch(images, out=out, jobs=1, stages_ref=STAGES, show_progress=False)
    for page, expect in ((out / "index.html", ["selenofix batch report", "IMG-000",
                                               "bad_input", "truncated PNG"]),
                         (out / "IMG-000" / "report.html", ["selenofix report: IMG-000",
                                                            "Footprint", "fixed"])):
        dom = chromium(tmp_path, "--dump-dom", page.as_uri())
        assert dom.returncode == 0, dom.stderr[-2000:]
        for text in expect:
            assert text in dom.stdout, f"{text!r} not rendered in {page.name}"
        assert dom.stdout.count("data:image/png;base64,") >= 1
        errors = [ln for ln in dom.stderr.splitlines()
                  if "CONSOLE" in ln and "ERROR" in ln.upper().split("CONSOLE")[0]]
        assert not errors, errors
        shot = tmp_path / f"{page.parent.name}-{page.stem}.png"
        done = chromium(tmp_path, f"--screenshot={shot}", "--window-size=1200,1500",
                        page.as_uri())
        assert done.returncode == 0 and shot.stat().st_size > 20_000
        keep = os.environ.get("SELENOFIX_SCREENSHOTS")
        if keep:
            shutil.copy(shot, Path(keep) / shot.name)
