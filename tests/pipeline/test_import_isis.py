"""Tests of ``selenofix import-isis`` and of the sample images it made."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli.main import main as cli
from pipeline.geometry.apollo_metric import ApolloMetricCamera
from pipeline.geometry.camera import Pose, camera_from_sidecar, footprint, project_world
from pipeline.geometry.selenography import latlon_to_xyz
from pipeline.io.isis import read_cube_geometry
from pipeline.io.sidecar import load_sidecar

REPO = Path(__file__).resolve().parents[2]
SAMPLES = REPO / "sample_images"
CUBE = REPO / "data" / "isis" / "AS15-M-0297_crop.cub"

# IAU craters inside AS15-M-0297 (gazetteer 2015: lat, lon E, diameter km; LOLA LDEM_4 height
# km) and where a person sees their centres in sample_images/AS15-M-0297.png (u, v px), read
# off zoomed views (docs/cameras.md).
SEEN_0297 = {
    "Gagarin T": (-19.3291, 144.7548, 26.42, 2.828, (429.0, 265.0)),
    "Levi-Civita A": (-20.4825, 143.9071, 18.05, 2.082, (349.5, 495.5)),
    "Andronov": (-22.6807, 146.1082, 16.57, 2.646, (795.5, 768.5)),
    "Levi-Civita F": (-23.4158, 145.3956, 14.77, 1.384, (715.0, 915.5)),
    "Isaev N": (-18.6763, 147.2503, 22.36, -1.770, (782.0, 70.0)),
    "Denning L": (-18.6943, 143.4183, 22.53, 3.335, (187.5, 211.0)),
}


def test_import_cube_itself(tmp_path):
    out = tmp_path / "crop.json"
    assert cli(["import-isis", str(CUBE), "--out", str(out)]) == 0
    sc = load_sidecar(out)
    cam = camera_from_sidecar(sc.camera, path=out)
    assert isinstance(cam, ApolloMetricCamera) and (cam.width, cam.height) == (500, 500)
    geo = read_cube_geometry(CUBE)
    assert np.allclose(sc.prior.position_km, geo.pose.center_km, atol=1e-9)
    assert np.allclose(sc.prior.cam_from_world_rotation, geo.pose.R, atol=1e-12)
    assert sc.time_utc == "1971-07-31T01:25:02.243Z"
    assert sc.extra["source"]["isis_cube"] == CUBE.name


def test_import_for_full_frame_png_with_perturbation(tmp_path):
    png = tmp_path / "AS15-M-0297.png"
    shutil.copyfile(SAMPLES / "AS15-M-0297.png", png)
    truth = tmp_path / "t.json"
    args = ["import-isis", str(CUBE), "--image", str(png), "--perturb-km", "3",
            "--perturb-deg", "0.3", "--seed", "297", "--truth", str(truth)]
    assert cli(args) == 0
    sc = load_sidecar(tmp_path / "AS15-M-0297.json")
    assert sc.image_id == "AS15-M-0297"
    cam = camera_from_sidecar(sc.camera)
    assert (cam.width, cam.height) == (1012, 1012)
    assert cam.fx == pytest.approx(672.198, abs=1e-3)
    t = Pose.from_dict(json.loads(truth.read_text()))
    assert np.linalg.norm(sc.prior.position_km - t.center_km) == pytest.approx(3.0, abs=1e-9)
    dR = sc.prior.cam_from_world_rotation @ t.R.T
    ang = np.degrees(np.arccos((np.trace(dR) - 1) / 2))
    assert ang == pytest.approx(0.3, abs=1e-6)
    # the committed sample is exactly this (same cube, same seed)
    committed = load_sidecar(SAMPLES / "AS15-M-0297.json")
    assert np.allclose(committed.prior.position_km, sc.prior.position_km, atol=1e-9)


def test_import_errors(tmp_path):
    assert cli(["import-isis", str(tmp_path / "none.cub")]) == 2
    bad = tmp_path / "bad.cub"
    bad.write_text("Object = IsisCube\nEnd_Object\nEnd\n")
    assert cli(["import-isis", str(bad), "--out", str(tmp_path / "x.json")]) == 2
    assert cli(["import-isis", str(CUBE), "--image", str(tmp_path / "no.png")]) == 2
    for bad_option in (["--perturb-km", "-3"], ["--perturb-deg", "nan"],
                       ["--perturb-km", "inf"], ["--position-sigma-km", "0"]):
        out = tmp_path / "p.json"
        assert cli(["import-isis", str(CUBE), "--out", str(out), *bad_option]) == 2, bad_option
        assert not out.exists()


@pytest.mark.parametrize("n", ["0295", "0296", "0297", "0298"])
def test_sample_sidecars_are_valid(n):
    sc = load_sidecar(SAMPLES / f"AS15-M-{n}.json")
    cam = camera_from_sidecar(sc.camera)
    pose = Pose(sc.prior.cam_from_world_rotation,
                -sc.prior.cam_from_world_rotation @ sc.prior.position_km)
    latlon, _ = footprint(cam, pose)
    assert -26 < latlon[:, 0].min() and latlon[:, 0].max() < -15
    assert 138 < latlon[:, 1].min() and latlon[:, 1].max() < 152
    assert sc.sun_direction @ pose.center_km / np.linalg.norm(pose.center_km) > 0.2


def _pose(doc):
    return Pose.from_center(np.array(doc["cam_from_world_rotation"]),
                            np.array(doc["position_km"]))


def test_footprint_contains_the_craters_a_person_sees():
    sc = json.loads((SAMPLES / "AS15-M-0297.json").read_text())
    cam = camera_from_sidecar(sc["camera"])
    truth = _pose(json.loads((SAMPLES / "AS15-M-0297.truth.json").read_text()))
    prior = _pose(sc["prior"])
    from pipeline.catalogue.catalogue import Catalogue

    lat, lon, d, h, seen = (np.array([v[i] for v in SEEN_0297.values()]) for i in range(5))
    cat = Catalogue.from_arrays(lat, lon, d, h_km=h, names=list(SEEN_0297), source="iau")
    for pose in (truth, prior):
        latlon, _ = footprint(cam, pose)
        assert len(cat.within_footprint(latlon)) == len(SEEN_0297)
    uv, front = project_world(cam, truth, latlon_to_xyz(lat, lon, h))
    assert front.all()
    err = np.linalg.norm(uv - seen, axis=1)
    assert np.all(err < 12.0), dict(zip(SEEN_0297, err.round(1), strict=True))
    assert np.median(err) < 4.0


def test_a_camera_other_than_the_apollo_metric_is_refused(tmp_path):
    from pipeline.core.errors import InputError
    from pipeline.io.isis import read_cube_geometry

    data = CUBE.read_bytes()
    old = b"InstrumentId     = METRIC"
    assert data.count(old) == 1
    cube = tmp_path / "nac.cub"  # the same bytes but the instrument (same length: offsets hold)
    cube.write_bytes(data.replace(old, b"InstrumentId     = NACL  "))
    with pytest.raises(InputError, match="APOLLO 15 NACL is not one selenofix models"):
        read_cube_geometry(cube)
    assert cli(["import-isis", str(cube), "--out", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()
