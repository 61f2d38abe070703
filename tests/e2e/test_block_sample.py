"""``selenofix block`` on two real Apollo 15 frames (AS15-M-0297, 0298): the joint fixes
hold against the WAC-registered references, the files are complete, bad input is one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.cli.main import main as cli

FRAMES = ("AS15-M-0297", "AS15-M-0298")


@pytest.fixture(scope="module")
def block_runs(tmp_path_factory, repo_root):
    out = tmp_path_factory.mktemp("block")
    img = repo_root / "sample_images"
    assert cli(["run", *(str(img / f"{i}.png") for i in FRAMES), "--out", str(out), "--to",
                "resect", "--no-report", "--quiet", "--set",
                "resect.max_position_sigma_gsd=.inf"]) == 0
    assert cli(["block", str(out)]) == 0
    return out


def test_two_frames_jointly_within_3_sigma_of_the_reference(block_runs, repo_root):
    """Measured: 0297 0.41 -> 0.44 km, 0298 0.68 -> 0.65 km from the reference, m 1.6 and
    2.5 (the joint sigma keeps the catalogue's regional error: 0.26 km largest axis)."""
    for iid in FRAMES:
        fix = json.loads((block_runs / "block" / f"{iid}.fix.json").read_text())
        single = json.loads((block_runs / iid / "fix.json").read_text())
        ref = json.loads((repo_root / "sample_images" / f"{iid}.wac_reference.json").read_text())
        assert fix["status"] == "fixed" and fix["source"] == "block"
        assert fix["stages"] == single["stages"]
        assert fix["n_detected"] == single["n_detected"] and fix["n_inliers"] > 15
        C, P = np.array(fix["position_km"]), np.array(fix["position_cov_km2"])
        e = C - np.array(ref["position_km"])
        assert np.sqrt(e @ np.linalg.solve(P, e)) < 3.0
        assert np.linalg.norm(e) < 0.75
        assert fix["n_ties"] > 50 and fix["tie_rms_px"] < 1.0
        assert 0.15 < np.sqrt(np.max(np.diag(P))) < 0.4


def test_block_files(block_runs):
    doc = json.loads((block_runs / "block" / "block.json").read_text())
    assert doc["n_fixed"] == 2 and doc["n_ties"] > 50 and doc["n_shared_craters"] >= 5
    assert doc["pairs"][0]["ransac_inliers"] > 500
    cnet = (block_runs / "block" / "block_cnet.pvl").read_text()
    assert cnet.count("Object = ControlPoint") == doc["control_network"]["points"]
    assert "APOLLO15/METRIC/1971-07-31T01:25:02.243" in cnet
    html = (block_runs / "block" / "report.html").read_text()
    assert "AS15-M-0297.fix.json" in html and "<svg" in html


def test_bad_input_is_one_line(block_runs, tmp_path, capsys):
    assert cli(["block", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "selenofix: error:" in err
    assert cli(["block", str(block_runs / FRAMES[0])]) == 2  # one frame is no block
    assert "two or more" in capsys.readouterr().err
    assert cli(["block", str(block_runs), "--alpha", "2"]) == 2
    assert "--alpha" in capsys.readouterr().err
    assert cli(["block", str(block_runs), "--regional-sigma-km", "nan"]) == 2
    assert "--regional-sigma-km" in capsys.readouterr().err


def test_a_frame_without_an_estimate_is_left_out_with_its_reason(block_runs, tmp_path):
    """0298's run as if it had ended at identify (no resect result): the block keeps 0297 and
    writes 0298 no_fix, naming why."""
    import shutil

    out = tmp_path / "runs"
    shutil.copytree(block_runs, out, symlinks=True, ignore=shutil.ignore_patterns("block"))
    path = out / FRAMES[1] / "fix.json"
    fix = json.loads(path.read_text())
    fix = {"schema": fix["schema"], "image_id": fix["image_id"], "status": "no_fix",
           "reason": "identify: 3 inliers, fewer than 8",
           "stages": {k: v for k, v in fix["stages"].items() if k != "resect"}}
    path.write_text(json.dumps(fix))
    assert cli(["block", str(out), "--no-ties"]) == 0
    bad = json.loads((out / "block" / f"{FRAMES[1]}.fix.json").read_text())
    good = json.loads((out / "block" / f"{FRAMES[0]}.fix.json").read_text())
    assert bad["status"] == "no_fix" and "position_km" not in bad
    assert "no single-frame estimate" in bad["reason"] and "3 inliers" in bad["reason"]
    assert good["status"] == "fixed" and good["block"]["frames"] == [FRAMES[0]]
