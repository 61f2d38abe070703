"""The ISIS control network writer: PVL that the project's reader and ``pvl`` parse, with only
the keywords ISIS's own PVL reader (``ControlPointV0005``) takes, and the ISIS serial numbers of
Apollo Metric labels."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from pipeline.io.isis import isis_serial_number, read_control_network, read_cube_geometry
from pipeline.io.isis_cnet import ControlPoint, Measure, control_network_pvl

REPO = Path(__file__).resolve().parents[3]

# keywords ISIS's ControlPointV0005(PvlObject) and ControlNetVersioner accept (ISIS source)
ISIS_NETWORK_KEYS = {"NetworkId", "TargetName", "UserName", "Created", "LastModified",
                     "Description", "Version"}
ISIS_POINT_KEYS = {"PointId", "ChooserName", "DateTime", "AprioriXYZSourceFile",
                   "AprioriRadiusSourceFile", "JigsawRejected", "EditLock", "Ignore", "AprioriX",
                   "AprioriY", "AprioriZ", "AdjustedX", "AdjustedY", "AdjustedZ",
                   "LatitudeConstrained", "LongitudeConstrained", "RadiusConstrained",
                   "PointType", "AprioriXYZSource", "AprioriRadiusSource",
                   "AprioriCovarianceMatrix", "AdjustedCovarianceMatrix"}
ISIS_MEASURE_KEYS = {"SerialNumber", "SerialNumberIndex", "ChooserName", "Sample", "Line",
                     "SampleResidual", "LineResidual", "DateTime", "Diameter", "EditLock",
                     "Ignore", "JigsawRejected", "AprioriSample", "AprioriLine", "SampleSigma",
                     "LineSigma", "Reference", "MeasureType"}


def _pvl(text: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        import pvl

        return pvl.loads(text)["ControlNetwork"]


def _network(n_points: int = 3):
    rng = np.random.default_rng(1)
    pts = []
    for i in range(n_points):
        xyz = rng.normal(size=3)
        xyz = xyz / np.linalg.norm(xyz) * 1737.4e3
        A = rng.normal(size=(3, 3))
        ms = [Measure(f"APOLLO15/METRIC/1971-07-31T01:25:0{k}.243", 100.5 + i, 200.25 + k,
                      0.6, 0.7, "2026-12-22T05:00:00") for k in range(1 + i % 2)]
        pts.append(ControlPoint(f"lroc:{i}", xyz, A @ A.T * 1e4, ms))
    return pts


def check_isis_keywords(net) -> None:
    """Every keyword is one ISIS's PVL control network reader takes."""
    keys = {k for k, _ in net.items() if k != "ControlPoint"}
    assert keys <= ISIS_NETWORK_KEYS, keys - ISIS_NETWORK_KEYS
    for k, pt in net.items():
        if k != "ControlPoint":
            continue
        pkeys = {kk for kk, _ in pt.items() if kk != "ControlMeasure"}
        assert pkeys <= ISIS_POINT_KEYS, pkeys - ISIS_POINT_KEYS
        assert pt["PointType"] in ("Fixed", "Constrained", "Free")
        assert len(pt["AprioriCovarianceMatrix"]) == 6
        for mk, m in pt.items():
            if mk == "ControlMeasure":
                mkeys = {kk for kk, _ in m.items()}
                assert mkeys <= ISIS_MEASURE_KEYS, mkeys - ISIS_MEASURE_KEYS
                assert str(m["MeasureType"]).lower() in ("candidate", "manual",
                                                        "registeredpixel", "registeredsubpixel")


def test_network_round_trip():
    pts = _network()
    text = control_network_pvl(pts, network_id="t", description="test",
                               created="2026-12-22T05:00:00", chooser="selenofix test",
                               source_file="unified.parquet")
    net = _pvl(text)
    assert net["Version"] == 5
    check_isis_keywords(net)
    back = read_control_network_text(text)
    assert [p["id"] for p in back] == [p.point_id for p in pts]
    for p, b in zip(pts, back, strict=True):
        assert [(m["serial"], m["sample"], m["line"]) for m in b["measures"]] == \
            [(m.serial, m.sample, m.line) for m in p.measures]
    raw = [v for k, v in net.items() if k == "ControlPoint"]
    for p, r in zip(pts, raw, strict=True):
        xyz = [float(r[k].value if hasattr(r[k], "value") else r[k]) for k in
               ("AprioriX", "AprioriY", "AprioriZ")]
        assert xyz == [float(v) for v in p.xyz_m]  # repr: exact
        c = [float(v) for v in r["AprioriCovarianceMatrix"]]
        assert c == [p.cov_m2[0, 0], p.cov_m2[0, 1], p.cov_m2[0, 2], p.cov_m2[1, 1],
                     p.cov_m2[1, 2], p.cov_m2[2, 2]]


def read_control_network_text(text: str) -> list[dict]:
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".pvl", delete=False) as fh:
        fh.write(text)
    try:
        return read_control_network(fh.name)
    finally:
        Path(fh.name).unlink()


def test_bad_points_are_refused():
    p = _network(1)[0]
    kw = dict(network_id="t", description="d", created="2026-12-22T05:00:00", chooser="c",
              source_file="s")
    with pytest.raises(ValueError, match="no measure"):
        control_network_pvl([ControlPoint("x", p.xyz_m, p.cov_m2)], **kw)
    with pytest.raises(ValueError, match="symmetric"):
        control_network_pvl([ControlPoint("x", p.xyz_m, p.cov_m2 + np.triu(np.ones((3, 3))),
                                          p.measures)], **kw)
    with pytest.raises(ValueError, match="finite"):
        control_network_pvl([ControlPoint("x", p.xyz_m * np.nan, p.cov_m2, p.measures)], **kw)
    with pytest.raises(ValueError, match="quotes"):
        control_network_pvl([ControlPoint('x"', p.xyz_m, p.cov_m2, p.measures)], **kw)


def test_serial_numbers_of_real_apollo_labels(shared_data):
    """The serial numbers of the 7 Apollo 15 labels beside the real ISIS network are those its
    measures name their cubes by (``data/isis/apollo_network/images.json``, derived from it)."""
    from pipeline.io.isis import read_label

    images = json.loads((REPO / "data" / "isis" / "apollo_network" / "images.json").read_text())
    for isd_name, info in images.items():
        lbl = shared_data / "isis_apollo_network" / isd_name.replace(".isd", ".pvl")
        assert isis_serial_number(read_label(lbl)["IsisCube"]["Instrument"]) == info["serial"]
    assert len(images) == 7


def test_serial_number_of_the_committed_cubes():
    for name, start in (("AS15-M-0297", "01:25:02.243"), ("AS15-M-0298", "01:25:27.457")):
        geo = read_cube_geometry(REPO / "data" / "isis" / f"{name}_crop.cub")
        serial = f"APOLLO15/METRIC/1971-07-31T{start}"
        assert geo.source["serial_number"] == serial
        side = json.loads((REPO / "sample_images" / f"{name}.json").read_text())
        assert side["source"]["isis_serial_number"] == serial  # as import-isis writes it
    assert isis_serial_number({"SpacecraftName": "LUNAR RECONNAISSANCE ORBITER",
                               "InstrumentId": "NACL", "StartTime": "2010"}) is None
