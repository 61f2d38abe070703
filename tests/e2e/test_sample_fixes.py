"""The four sample frames' decisions and declared precision against their WAC references.

AS15-M-0295..0298 (real Apollo 15 Metric frames, priors 5 km / 0.6 deg off): every integrity
check passes, so each is fixed, its precision declared (0.34-0.40 km, 1.9-2.3 GSD at most);
the independent reference, each frame registered to the LROC WAC mosaic draped on LOLA
(``sample_images/*.wac_reference.json``, repeatable to 0.04-0.07 km), must lie within 3 sigma
of the declared covariance. Under a 2 GSD cap (``resect.max_position_sigma_gsd=2``, the
setting for terrain-relative navigation) 0297 stays fixed and the other three end no_fix,
their estimate kept as ``rejected_estimate``, the failed check with its value and limit, the
counts in ``OUT/<image_id>/fix.json`` (what the batch index reads).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.cli.main import main as cli

FRAMES = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")


@pytest.fixture(scope="module")
def runs(two_fixed_runs, repo_root, tmp_path_factory):
    """Each frame's image folder through resect (0297 and 0298 from the shared fixture, 0295
    and 0296 in a folder of their own: the shared one is exported whole by other tests)."""
    out = tmp_path_factory.mktemp("runs_0295_0296")
    for name in FRAMES[:2]:
        assert cli(["run", str(repo_root / "sample_images" / f"{name}.png"), "--out",
                    str(out), "--to", "resect", "--no-report", "--quiet"]) == 0
    return {name: (out if name in FRAMES[:2] else two_fixed_runs) / name for name in FRAMES}


def _fix(image_dir) -> dict:
    return json.loads((image_dir / "fix.json").read_text())


@pytest.mark.parametrize("name", FRAMES)
def test_each_frame_is_fixed_within_its_own_3_sigma_of_the_reference(runs, repo_root, name):
    fix = _fix(runs[name])
    assert fix["status"] == "fixed", fix.get("reason")
    ref = json.loads((repo_root / "sample_images" / f"{name}.wac_reference.json").read_text())
    C = np.array(fix["position_km"])
    cov = np.array(fix["position_cov_km2"])
    e = C - np.array(ref["position_km"])
    m = float(np.sqrt(e @ np.linalg.solve(cov, e)))
    assert m < 3.0, f"{name}: Mahalanobis {m:.2f} from the WAC reference"
    assert np.linalg.norm(e) < 0.8
    # the declared precision: the largest sigma, the axes' sigmas that make up the trace
    p = fix["precision"]
    assert 0.3 < p["sigma_max_km"] < 0.45 and 1.5 < p["sigma_max_gsd"] < 2.6
    assert p["sigma_max_gsd"] == pytest.approx(p["sigma_max_km"] / fix["gsd_nadir_km"])
    s = np.array([p["sigma_km"][k] for k in ("along_track", "cross_track", "radial")])
    assert np.sum(s**2) == pytest.approx(np.trace(cov), rel=1e-9)
    assert s[2] < min(s[:2])  # radial: the best determined, from the image scale
    checks = fix["integrity"]
    assert all(c["passed"] for c in checks.values())
    assert checks["sigma_vs_prior"]["threshold"] == pytest.approx(0.5 * 5.0)
    assert checks["position_sigma"]["threshold"] == 5.0  # the km cap; the GSD cap is off


def test_the_declared_covariance_holds_over_the_four_frames(runs, repo_root):
    """NEES of the four positions against the references: 2.1-3.8 each (3 dof), mean 2.7."""
    nees = []
    for name in FRAMES:
        fix = _fix(runs[name])
        ref = json.loads((repo_root / "sample_images" / f"{name}.wac_reference.json")
                         .read_text())
        e = np.array(fix["position_km"]) - np.array(ref["position_km"])
        nees.append(float(e @ np.linalg.solve(np.array(fix["position_cov_km2"]), e)))
    assert 1.0 < np.mean(nees) < 5.0, nees


def test_a_2_gsd_cap_refuses_three_and_keeps_what_was_found(runs, repo_root, tmp_path):
    out = tmp_path / "capped"
    for name in FRAMES:
        src = runs[name]
        dst = out / name
        dst.mkdir(parents=True)
        for stage in ("01_correct", "02_detect", "03_identify"):  # reuse the stages before
            (dst / stage).symlink_to(src / stage)
        assert cli(["run", str(repo_root / "sample_images" / f"{name}.png"), "--out", str(out),
                    "--to", "resect", "--no-report", "--quiet",
                    "--set", "resect.max_position_sigma_gsd=2"]) == 0
    status = {name: _fix(out / name)["status"] for name in FRAMES}
    assert status == {"AS15-M-0295": "no_fix", "AS15-M-0296": "no_fix",
                      "AS15-M-0297": "fixed", "AS15-M-0298": "no_fix"}
    for name in ("AS15-M-0295", "AS15-M-0296", "AS15-M-0298"):
        capped, free = _fix(out / name), _fix(runs[name])
        assert capped["reason"].startswith("integrity: position_sigma")
        (failed,) = capped["failed_checks"]
        assert failed["check"] == "position_sigma"
        assert failed["limit"] == pytest.approx(2.0 * capped["gsd_nadir_km"])
        assert 0.0 < failed["value"] - failed["limit"] < 0.06  # over by 16-51 m
        rej = capped["rejected_estimate"]
        assert rej["position_km"] == free["position_km"]
        assert rej["position_cov_km2"] == free["position_cov_km2"]
        assert "position_km" not in capped and "not a fix" in rej["note"]
        for k in ("n_detected", "n_candidates", "n_inliers"):
            assert capped[k] == free[k] and capped[k] > 0
    # the report shows the failed check with its value and limit, and the rejected estimate
    from pipeline.run.report import write_image_report

    page = write_image_report(out / "AS15-M-0298").read_text()
    assert "<th>failed check</th><th>value</th><th>limit</th>" in page
    assert "<td>position_sigma</td>" in page and "The rejected estimate (not a fix)" in page
