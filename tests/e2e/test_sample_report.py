"""The report of a run shows that run's stages, not the last full run's."""

from __future__ import annotations

import json

from pipeline.cli import main as cli


def test_a_run_that_stops_early_reports_its_own_stages(tmp_path, repo_root):
    img = repo_root / "sample_images" / "AS15-M-0297.png"
    assert cli(["run", str(img), "--out", str(tmp_path), "--to", "resect", "--quiet"]) == 0
    image_dir = tmp_path / "AS15-M-0297"
    assert "Residuals against the noise model" in (image_dir / "report.html").read_text()
    # the same image with every pixel masked: no_fix at detect; identify's and resect's
    # folders of the first run stay (and are still their stages' latest)
    assert cli(["run", str(img), "--out", str(tmp_path), "--to", "resect", "--quiet",
                "--set", "correct.border_px=100000"]) == 0
    fix = json.loads((image_dir / "fix.json").read_text())
    assert fix["status"] == "no_fix" and "no valid pixel" in fix["reason"]
    assert (image_dir / "04_resect" / "latest").exists()
    report = (image_dir / "report.html").read_text()
    assert 'class="no_fix"' in report and "Residuals against the noise model" not in report
