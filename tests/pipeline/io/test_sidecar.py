"""The image sidecar loader."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.io.sidecar import load_sidecar, sidecar_path_for, write_sidecar
from tests.pipeline.toy_data import SIDECAR


def write(tmp_path, doc, name="x.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return p


def test_valid_sidecar_loads_and_keeps_unknown_keys(tmp_path):
    doc = copy.deepcopy(SIDECAR)
    doc["mission"] = {"name": "Apollo 15"}
    s = load_sidecar(write(tmp_path, doc))
    assert s.image_id == "TOY-0001"
    assert s.prior.position_km.shape == (3,) and s.prior.position_sigma_km == 5.0
    np.testing.assert_allclose(s.sun_direction, [1, 0, 0])
    assert s.extra == {"mission": {"name": "Apollo 15"}}


def _without(key_path):
    doc = copy.deepcopy(SIDECAR)
    *parents, last = key_path.split(".")
    node = doc
    for k in parents:
        node = node[k]
    del node[last]
    return doc


def _with(key_path, value):
    doc = copy.deepcopy(SIDECAR)
    *parents, last = key_path.split(".")
    node = doc
    for k in parents:
        node = node[k]
    node[last] = value
    return doc


@pytest.mark.parametrize("doc, match", [
    (_without("image_id"), "missing key 'image_id'"),
    (_without("camera.fx"), "missing key 'camera.fx'"),
    (_without("prior.position_km"), "missing key 'prior.position_km'"),
    (_without("sun"), "missing key 'sun'"),
    (_with("camera.fx", "672"), "key 'camera.fx' must be a number, got str"),
    (_with("camera.width", 10.5), "key 'camera.width' must be an integer"),
    (_with("prior.position_km", [1, 2]), r"must have shape \(3,\)"),
    (_with("prior.cam_from_world_rotation", [[2, 0, 0], [0, 1, 0], [0, 0, 1]]),
     "not a rotation matrix"),
    (_with("sun.direction", [2, 0, 0]), "must be a unit vector"),
    (_with("schema", "selenofix.image/0"), "key 'schema' must be"),
    (_with("prior.frame", "J2000"), "must be 'MOON_ME'"),
    (_with("time_utc", "yesterday"), "key 'time_utc' must be an ISO 8601 time"),
    (_with("time_utc", "1971-13-31T01:25:02"), "key 'time_utc' must be an ISO 8601 time"),
])
def test_bad_sidecars_name_the_key(tmp_path, doc, match):
    with pytest.raises(InputError, match=match) as info:
        load_sidecar(write(tmp_path, doc))
    assert str(tmp_path) in str(info.value)


@pytest.mark.parametrize("t", ["1971-07-31T01:25:02.243Z", "1971-07-31 01:25:02",
                               "2024-02-29T23:59:59+00:00", "2009-06-18"])
def test_iso_times_load(tmp_path, t):
    assert load_sidecar(write(tmp_path, _with("time_utc", t))).time_utc == t


def test_nan_is_refused(tmp_path):
    text = json.dumps(SIDECAR).replace('"fx": 100.0', '"fx": NaN')
    with pytest.raises(InputError, match="not a valid JSON sidecar"):
        load_sidecar(write(tmp_path, text))
    text = json.dumps(SIDECAR).replace("[1850.0, 0.0, 0.0]", "[1850.0, NaN, 0.0]")
    with pytest.raises(InputError, match="NaN"):
        load_sidecar(write(tmp_path, text))


def test_missing_and_not_json(tmp_path):
    with pytest.raises(InputError, match="sidecar not found"):
        load_sidecar(tmp_path / "none.json")
    with pytest.raises(InputError, match="not a valid JSON"):
        load_sidecar(write(tmp_path, "{"))


def test_sidecar_path_and_write(tmp_path):
    img = tmp_path / "A.png"
    assert sidecar_path_for(img) == tmp_path / "A.json"
    (tmp_path / "A.png.json").write_text("{}")
    assert sidecar_path_for(img) == tmp_path / "A.png.json"
    doc = copy.deepcopy(SIDECAR)
    doc["prior"]["position_km"] = np.array([1800.0, 1.0, 2.0])
    s = write_sidecar(tmp_path / "B.json", doc)
    assert load_sidecar(tmp_path / "B.json").prior.position_km.tolist() == [1800.0, 1.0, 2.0]
    assert s.image_id == "TOY-0001"
    with pytest.raises(InputError):
        write_sidecar(tmp_path / "C.json", _without("camera"))
    assert not (tmp_path / "C.json").exists()
