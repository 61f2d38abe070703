"""``selenofix export-isis`` on real Apollo 15 frames: the measures are the fix's own
residuals against the points, the overlapping frames share points, bad input exits 2."""

from __future__ import annotations

import csv
import json
import shutil
import warnings

import numpy as np
import pytest

from pipeline.cli.main import main as cli
from pipeline.geometry.camera import Pose, camera_from_sidecar, project_world
from pipeline.io.isis import read_control_network
from tests.pipeline.io.test_isis_cnet import check_isis_keywords


def _points(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        import pvl

        net = pvl.load(str(path))["ControlNetwork"]
    return net, [v for k, v in net.items() if k == "ControlPoint"]


def _value(v):
    return float(v.value if hasattr(v, "value") else v)


def test_network_of_two_fixed_frames(two_fixed_runs, tmp_path, repo_root):
    runs = two_fixed_runs
    cnet = tmp_path / "net.pvl"
    assert cli(["export-isis", str(runs), "--cnet", str(cnet)]) == 0
    net, raw = _points(cnet)
    check_isis_keywords(net)
    points = read_control_network(cnet)
    by_id = {p["id"]: p for p in points}
    xyz = {str(r["PointId"]): np.array([_value(r[k]) for k in ("AprioriX", "AprioriY",
                                                              "AprioriZ")]) for r in raw}
    n_meas = 0
    for name in ("AS15-M-0297", "AS15-M-0298"):
        fix = json.loads((runs / name / "fix.json").read_text())
        assert fix["status"] == "fixed"
        side = json.loads((repo_root / "sample_images" / f"{name}.json").read_text())
        serial = side["source"]["isis_serial_number"]
        cam = camera_from_sidecar(side["camera"])
        pose = Pose.from_center(np.array(fix["cam_from_world_rotation"]),
                                np.array(fix["position_km"]))
        res = next((runs / name).glob("04_resect/v*/residuals.csv"))
        rows = list(csv.DictReader(open(res, newline="")))
        assert len(rows) == fix["n_inliers"] >= 12
        for r in rows:
            m = next(m for m in by_id[r["catalogue_id"]]["measures"] if m["serial"] == serial)
            uv = np.array([m["sample"] - 0.5, m["line"] - 0.5])
            proj = project_world(cam, pose, xyz[r["catalogue_id"]][None] / 1000.0)[0][0]
            # measure minus the projected point is the fix's residual: the same point and pose
            assert np.allclose(uv - proj, [float(r["du_px"]), float(r["dv_px"])], atol=3e-4)
        n_meas += len(rows)
    assert sum(len(p["measures"]) for p in points) == n_meas
    tied = [p for p in points if len(p["measures"]) == 2]
    assert len(tied) >= 10 and len(points) == n_meas - len(tied)  # the frames overlap
    # the a-priori covariance is resect's catalogue model: 0.03 D horizontal, 0.035 D vertical
    from pipeline.catalogue.catalogue import load_catalogue
    from pipeline.resect.noise import NoiseModel, catalogue_sigmas

    cat = load_catalogue(repo_root / "data" / "catalogue" / "unified.parquet")
    for r in raw:
        pid = str(r["PointId"])
        D = np.asarray(cat.column("diameter_km"), float)[cat.rows_of_ids(np.array([pid]))]
        s_xy, s_h = (float(v[0]) * 1000.0 for v in catalogue_sigmas(D, model=NoiseModel()))
        c = [float(v) for v in r["AprioriCovarianceMatrix"]]
        C = np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])
        up = xyz[pid] / np.linalg.norm(xyz[pid])
        assert up @ C @ up == pytest.approx(s_h ** 2, rel=1e-9)
        assert np.trace(C) - up @ C @ up == pytest.approx(2 * s_xy ** 2, rel=1e-9)


def test_scan_pixels_and_bad_input(two_fixed_runs, tmp_path, repo_root):
    runs = two_fixed_runs
    a, b = tmp_path / "image.pvl", tmp_path / "scan.pvl"
    assert cli(["export-isis", str(runs / "AS15-M-0297"), "--cnet", str(a)]) == 0
    assert cli(["export-isis", str(runs / "AS15-M-0297"), "--cnet", str(b), "--scan"]) == 0
    pa, pb = read_control_network(a), read_control_network(b)
    s = 22900 / 1012  # the full scan's pixels per pixel of the 1012 px rendering
    for p, q in zip(pa, pb, strict=True):
        (m,), (n,) = p["measures"], q["measures"]
        assert n["sample"] == pytest.approx(0.5 + (m["sample"] - 0.5) * s, abs=1e-9)
        assert n["line"] == pytest.approx(0.5 + (m["line"] - 0.5) * s, abs=1e-9)
    # no fixed image: exit 2, nothing written
    lost = tmp_path / "nofix" / "X"
    lost.mkdir(parents=True)
    (lost / "fix.json").write_text(json.dumps({"status": "no_fix", "image_id": "X",
                                               "reason": "integrity"}))
    assert cli(["export-isis", str(lost), "--cnet", str(tmp_path / "none.pvl")]) == 2
    assert not (tmp_path / "none.pvl").exists()
    # a sidecar without the serial number: exit 2 naming it
    copy = tmp_path / "copy" / "AS15-M-0297"
    shutil.copytree(runs / "AS15-M-0297", copy, symlinks=True)
    side = json.loads((repo_root / "sample_images" / "AS15-M-0297.json").read_text())
    del side["source"]["isis_serial_number"]
    meta = tmp_path / "no_serial.json"
    meta.write_text(json.dumps(side))
    from pipeline.run.store import sha256_file

    man_path = next(copy.glob("04_resect/v*/manifest.json"))
    man = json.loads(man_path.read_text())
    man["inputs"]["meta"] = {"path": str(meta), "sha256": sha256_file(meta)}
    man_path.write_text(json.dumps(man))
    assert cli(["export-isis", str(copy), "--cnet", str(tmp_path / "x.pvl")]) == 2
    assert not (tmp_path / "x.pvl").exists()
    # two images fixed with different catalogue error models: refused
    mixed = tmp_path / "mixed"
    shutil.copytree(runs / "AS15-M-0298", mixed / "AS15-M-0298", symlinks=True)
    shutil.copytree(runs / "AS15-M-0297", mixed / "AS15-M-0297", symlinks=True)
    mp = next((mixed / "AS15-M-0298").glob("04_resect/v*/manifest.json"))
    m2 = json.loads(mp.read_text())
    m2["config"]["cat_sigma_xy_rel"] = 0.01
    mp.write_text(json.dumps(m2))
    assert cli(["export-isis", str(mixed), "--cnet", str(tmp_path / "x.pvl")]) == 2
    # a sidecar changed since the fix
    meta.write_text(json.dumps(side) + " ")
    assert cli(["export-isis", str(copy), "--cnet", str(tmp_path / "x.pvl")]) == 2
    # a resect file edited since the stage wrote it (its SHA-256 in the manifest): refused,
    # by ortho too
    edited = tmp_path / "edited" / "AS15-M-0297"
    shutil.copytree(runs / "AS15-M-0297", edited, symlinks=True)
    residuals = next(edited.glob("04_resect/v*/residuals.csv"))
    residuals.write_text(residuals.read_text() + "x\n")
    assert cli(["export-isis", str(edited), "--cnet", str(tmp_path / "e.pvl")]) == 2
    assert not (tmp_path / "e.pvl").exists()
    assert cli(["ortho", str(edited)]) == 2
    assert not (edited / "ortho.tif").exists()
