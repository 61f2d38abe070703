"""The report of a run shows that run's stages, not the last full run's."""

from __future__ import annotations

import json

from pipeline.cli.main import main as cli

RESIDUALS = "Residuals against the noise model"


def test_a_run_that_stops_early_reports_its_own_stages(tmp_path, repo_root):
    img = repo_root / "sample_images" / "AS15-M-0297.png"
    image_dir = tmp_path / "AS15-M-0297"

    def run(*args):
        assert cli(["run", str(img), "--out", str(tmp_path), "--to", "resect", "--quiet",
                    *args]) == 0
        return (image_dir / "report.html").read_text()

    assert RESIDUALS in run() and 'class="fixed"' in run()
    # stopped at detect with the same settings: the fix still holds, and is shown
    report = run("--to", "detect")
    assert 'class="fixed"' in report and RESIDUALS in report
    # other detections: fix.json (left as it was) is an earlier run's, not shown with them
    report = run("--to", "detect", "--set", "detect.min_confidence=0.6")
    assert 'class="partial"' in report and "fix.json is an earlier run" in report
    assert RESIDUALS not in report
    # every pixel masked: no_fix at detect; identify's and resect's folders of the first run
    # stay, and are still their stages' latest
    report = run("--set", "correct.border_px=100000")
    fix = json.loads((image_dir / "fix.json").read_text())
    assert fix["status"] == "no_fix" and "no valid pixel" in fix["reason"]
    assert (image_dir / "04_resect" / "latest").exists()
    assert 'class="no_fix"' in report and RESIDUALS not in report
