"""``import-isis`` of the real LRO NAC cube: the image it writes and its frame stand-in."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from pipeline.cli.main import main as cli
from pipeline.geometry.camera import FrameCamera, Pose, camera_from_sidecar, project_world
from pipeline.io.imageio import read_image
from pipeline.io.isis import read_linescan_camera
from pipeline.io.sidecar import load_sidecar

NAC = "images/lro_nac/M143947267L.cal.echo.crop.cub"


@pytest.fixture()
def cube(shared_data, tmp_path):
    path = tmp_path / "nac.cub"
    shutil.copyfile(shared_data / NAC, path)
    return path


def test_import_nac_writes_the_image_and_a_frame_stand_in(cube, tmp_path):
    out = tmp_path / "M143947267L.json"
    truth_file = tmp_path / "truth.json"
    assert cli(["import-isis", str(cube), "--out", str(out), "--truth", str(truth_file)]) == 0
    sc = load_sidecar(out)
    cam = camera_from_sidecar(sc.camera, path=out)
    assert isinstance(cam, FrameCamera) and (cam.width, cam.height) == (400, 400)
    src = sc.extra["source"]["linescan"]
    assert src["mirrored"] and src["stand_in_max_px"] < 1.0
    # NAC pixels are 0.5 m from 54 km: fx ~ focal / pitch = 99,946 px
    assert cam.fx == pytest.approx(699.62 / 0.007, rel=0.005)
    # the TIFF is the cube with its samples reversed
    tif = read_image(out.with_suffix(".tif"))[0]
    raw = np.asarray(read_image(cube)[0], dtype=float)
    assert np.array_equal(np.asarray(tif, dtype=float), raw[:, ::-1])
    # points the line-scan model puts at cube pixels land in the TIFF at (400 - u, v)
    linescan = read_linescan_camera(cube)
    rng = np.random.default_rng(5)
    uv = rng.uniform(0, 400, size=(200, 2))
    X = linescan.image_to_ground(uv)
    truth = Pose.from_dict(load_json(truth_file))
    got, front = project_world(cam, truth, X)
    assert front.all()
    want = np.c_[400.0 - uv[:, 0], uv[:, 1]]
    err = np.linalg.norm(got - want, axis=1)
    assert err.max() < 1.0 and np.sqrt(np.mean(err**2)) < 0.5
    # the Sun direction is the cube's SunPosition in MOON_ME
    sun = linescan.sun_me(linescan.dt_of_line([200.0]))[0]
    assert np.allclose(sc.sun_direction, sun / np.linalg.norm(sun), atol=1e-12)


def test_import_nac_refuses_image_option(cube, tmp_path):
    out = tmp_path / "x.json"
    png = tmp_path / "x.png"
    assert cli(["import-isis", str(cube), "--image", str(png), "--out", str(out)]) == 2
    assert not out.exists() and not out.with_suffix(".tif").exists()


def load_json(path):
    import json

    return json.loads(path.read_text())


def test_import_wac_is_refused_naming_the_push_frame(shared_data, tmp_path):
    cube = tmp_path / "wac.cub"
    shutil.copyfile(shared_data / "images/lro_wac/M1181493219CE.vis.odd.reduced.cub", cube)
    out = tmp_path / "wac.json"
    assert cli(["import-isis", str(cube), "--out", str(out)]) == 2
    assert not out.exists() and not out.with_suffix(".tif").exists()
