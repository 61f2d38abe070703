"""docs/your-own-images.md, step by step: each command and script of the page run as written
(``mine/`` a temporary folder), their sidecars checked against an independent truth.

(a) ISIS cube: the committed sample sidecar's camera and the cube's SPICE pose, and a fix;
(b) SPICE kernels: the closed-form orbit the kernels were written from; (c) PDS3 label: the
simulator's truth of the image the label describes; (d) by hand: a fix of the sample frame.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.io.sidecar import load_sidecar
from tests.conftest import REPO

DOC = REPO / "docs" / "your-own-images.md"


def _blocks(lang: str) -> list[str]:
    """The page's fenced code blocks of ``lang`` ("" for a bare fence), in order."""
    text = DOC.read_text(encoding="utf-8")
    return [m.group(2) for m in re.finditer(r"^```(\w*)\n(.*?)^```$", text, re.S | re.M)
            if m.group(1) == lang]


def _block(lang: str, needle: str) -> str:
    found = [b for b in _blocks(lang) if needle in b]
    assert len(found) == 1, f"one {lang or 'plain'} block with {needle!r} in {DOC.name}"
    return found[0]


def _sh(line: str, mine: Path) -> subprocess.CompletedProcess:
    """One command line of the page, run from the checkout's root, ``mine/`` -> ``mine``."""
    words = [str(mine / w.removeprefix("mine/")) if w.startswith("mine/")
             else str(mine) if w == "mine" else w for w in shlex.split(line)]
    if words[0] == "selenofix":
        words = [sys.executable, "-m", "pipeline.cli.main", *words[1:]]
    elif words[0] == "python":
        words = [sys.executable, *words[1:]]
    proc = subprocess.run(words, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{line}\n{proc.stderr}"
    return proc


def _angle_rad(r1, r2) -> float:
    """The angle of the rotation between two rotation matrices (||R1 - R2||_F is
    2 sqrt(2) sin(angle / 2): exact to 1e-16 where arccos of the trace is not)."""
    d = np.linalg.norm(np.asarray(r1, float) - np.asarray(r2, float))
    return float(2.0 * np.arcsin(min(1.0, d / (2.0 * np.sqrt(2.0)))))


def test_a_isis_cube_with_the_whole_frame(tmp_path):
    lines = _block("sh", "import-isis").strip().splitlines()
    assert len(lines) == 2
    _sh(lines[0], tmp_path)
    side = load_sidecar(tmp_path / "AS15-M-0297.json")
    sample = load_sidecar(REPO / "sample_images" / "AS15-M-0297.json")
    truth = json.loads((REPO / "sample_images" / "AS15-M-0297.truth.json").read_text())
    assert side.camera == sample.camera  # the committed sample: the same cube and image
    np.testing.assert_allclose(side.prior.position_km, truth["position_km"], atol=1e-9)
    assert _angle_rad(side.prior.cam_from_world_rotation,
                      truth["cam_from_world_rotation"]) < 1e-9
    run = _sh(lines[1], tmp_path)
    assert "AS15-M-0297: fixed" in run.stdout
    fix = json.loads((tmp_path / "runs" / "AS15-M-0297" / "fix.json").read_text())
    assert fix["status"] == "fixed"


def test_a_cube_alone_points_to_image(tmp_path):
    proc = _sh(f"selenofix import-isis data/isis/AS15-M-0297_crop.cub --out "
               f"{tmp_path / 'crop.json'}", tmp_path)
    assert "500 x 500 px" in proc.stderr and "--image" in proc.stderr
    assert load_sidecar(tmp_path / "crop.json").camera["width"] == 500


def test_b_spice_kernels(tmp_path):
    from tests.pipeline.io import spice_kernels as sk

    lines = _block("sh", "spice_kernels").strip().splitlines()
    assert len(lines) == 2
    metakernel, camera, utc = _sh(lines[0], tmp_path).stdout.split()
    assert Path(metakernel) == tmp_path / "kernels" / "simsat.tm"
    assert f"--instrument {camera} --time {utc}" in lines[1]  # the page's time is covered
    _sh(lines[1], tmp_path)
    side = load_sidecar(tmp_path / "SIM-0001.json")
    orbit = sk.SimulatedOrbit()
    truth = orbit.truth(orbit.et0 + 0.5 * orbit.duration_s)
    assert side.time_utc == utc
    assert np.linalg.norm(side.prior.position_km - truth["position_km"]) < 1e-3
    assert _angle_rad(side.prior.cam_from_world_rotation,
                      truth["cam_from_world_rotation"]) < 1e-6
    assert side.camera["fx"] == truth["fx"] and side.camera["cx"] == truth["cx"]


def test_c_pds3_label(tmp_path):
    _sh(_block("sh", "simulate render").strip(), tmp_path)
    truth = json.loads((tmp_path / "SIM-PDS.truth.json").read_text())
    label = _block("", "PDS_VERSION_ID")
    (tmp_path / "SIM-PDS.lbl").write_text(label)
    # the label's values are those of the rendered image, derived here from its truth
    R = np.array(truth["cam_from_world_rotation"])
    up = np.array(truth["position_km"]) / np.linalg.norm(truth["position_km"])
    east = np.cross([0.0, 0.0, 1.0], up)
    east /= np.linalg.norm(east)
    north_px = R @ np.cross(up, east)  # north seen in the image: (u, v) components
    azimuth = np.degrees(np.arctan2(north_px[1], north_px[0])) % 360.0
    assert f"NORTH_AZIMUTH            = {azimuth:.1f} <DEG>" in label
    assert f"{truth['camera']['fx'] * 0.010:.7f} <MM>" in label
    script = _block("python", "pvl.load").replace('"mine/', f'"{tmp_path}/')
    exec(compile(script, str(DOC), "exec"), {"__name__": "your_own_images"})
    side = load_sidecar(tmp_path / "SIM-PDS.pds3.json")
    np.testing.assert_allclose(side.prior.position_km, truth["position_km"], atol=1e-6)
    assert _angle_rad(side.prior.cam_from_world_rotation, R) < 1e-6
    assert side.camera["fx"] == pytest.approx(truth["camera"]["fx"], abs=1e-4)
    assert (side.camera["cx"], side.camera["cy"]) == (truth["camera"]["cx"],
                                                     truth["camera"]["cy"])
    sun = np.array(truth["sun"]["direction"])
    assert np.arccos(np.clip(side.sun_direction @ sun, -1, 1)) < 1e-5  # 4 decimals of deg


def test_d_by_hand(tmp_path):
    doc = json.loads(_block("json", '"schema": "selenofix.image/1"'))
    path = tmp_path / "AS15-M-0297.hand.json"
    path.write_text(json.dumps(doc))
    side = load_sidecar(path)
    truth = json.loads((REPO / "sample_images" / "AS15-M-0297.truth.json").read_text())
    # "the pose 3 km and 0.3 deg off SPICE's", as the page says
    assert np.linalg.norm(side.prior.position_km - truth["position_km"]) == pytest.approx(
        3.0, abs=0.01)
    assert np.degrees(_angle_rad(side.prior.cam_from_world_rotation,
                                 truth["cam_from_world_rotation"])) == pytest.approx(0.3, abs=0.01)
    run = _sh(_block("sh", "hand.json").strip(), tmp_path)
    assert "AS15-M-0297: fixed" in run.stdout
