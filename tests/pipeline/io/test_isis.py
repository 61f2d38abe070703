"""Tests of pipeline.io.isis: labels, binary SPICE tables, time, and the MOON_ME pose.

Real data: the Apollo 15 Metric crop cubes and the ISIS Apollo control network, as derived into
``data/isis/`` by ``scripts/derive_isis_data.py`` (no ``../shared`` needed).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from pipeline.core.config import DEFAULT_DEM
from pipeline.core.errors import InputError
from pipeline.geometry.camera import Pose, footprint, project_world, rays_world
from pipeline.geometry.selenography import me_from_pa_rotation, xyz_to_latlon
from pipeline.io.isis import (
    geometry_from_isd,
    interpolate_table,
    quat_to_matrix,
    read_cube_geometry,
    read_label,
    read_table,
    utc_to_et,
)

REPO = Path(__file__).resolve().parents[3]
ISIS = REPO / "data" / "isis"
CUBES = {"AS15-M-0297": ISIS / "AS15-M-0297_crop.cub", "AS15-M-0298": ISIS / "AS15-M-0298_crop.cub"}
SUMMARY = json.loads((ISIS / "geometry_summary.json").read_text())


def test_utc_to_et_known_epochs():
    assert utc_to_et("2000-01-01T11:58:55.816") == pytest.approx(0.0, abs=1e-3)  # J2000
    # the cube tables' ET was computed by SPICE from the label StartTime
    for name, cube in CUBES.items():
        label = read_label(cube)
        et = utc_to_et(label["IsisCube"]["Instrument"]["StartTime"].isoformat())
        assert et == pytest.approx(SUMMARY[f"{name}_crop.cub"]["et"], abs=2e-5)
    with pytest.raises(InputError):
        utc_to_et("yesterday")


def test_read_table_fields():
    t = read_table(CUBES["AS15-M-0297"], "InstrumentPointing")
    assert set(t["fields"]) == {"J2000Q0", "J2000Q1", "J2000Q2", "J2000Q3", "AV1", "AV2", "AV3",
                                "ET"}
    assert t["fields"]["ET"].shape == (1,)
    stats = read_table(CUBES["AS15-M-0297"], "CameraStatistics")
    assert "Latitude" in stats["fields"]["Name"].tolist()
    with pytest.raises(InputError, match="no table"):
        read_table(CUBES["AS15-M-0297"], "Nope")
    with pytest.raises(InputError, match="not found"):
        read_label(ISIS / "missing.cub")


def test_quaternion_and_interpolation():
    q = np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])  # rotation by 0.6 rad about z
    M = quat_to_matrix(q)
    assert np.allclose(M, Rotation.from_rotvec([0, 0, 0.6]).as_matrix())
    qs = np.array([[1.0, 0, 0, 0], q])
    mid = interpolate_table([0.0, 2.0], qs, 1.0, kind="quaternion")
    assert np.allclose(quat_to_matrix(mid), Rotation.from_rotvec([0, 0, 0.3]).as_matrix())
    assert np.allclose(interpolate_table([0.0, 2.0], [[0, 0, 0], [2, 4, 6]], 0.5), [0.5, 1, 1.5])
    with pytest.raises(ValueError):
        interpolate_table([0.0], [[1, 2, 3]], 10.0)


@pytest.mark.parametrize("name", sorted(CUBES))
def test_cube_geometry_matches_summary(name):
    geo = read_cube_geometry(CUBES[name])
    ref = SUMMARY[f"{name}_crop.cub"]
    assert geo.et == pytest.approx(ref["et"], abs=1e-6)
    assert np.max(np.abs(geo.position_j2000_km - ref["instrument_position_J2000_km"])) < 1e-3
    q = np.array(ref["instrument_pointing_J2000_to_camera_quat_q0q1q2q3"])
    assert np.max(np.abs(geo.inst_from_j2000 - quat_to_matrix(q))) < 1e-6
    qb = np.array(ref["body_rotation_J2000_to_PA_quat"])
    assert np.max(np.abs(geo.pa_from_j2000 - quat_to_matrix(qb))) < 1e-6
    me_pa = np.array(ref["body_constant_rotation_PA_to_ME_3x3_rowmajor"]).reshape(3, 3)
    assert np.max(np.abs(geo.me_from_pa - me_pa)) < 1e-12
    # the cube's constant rotation is NAIF's DE403 PA -> ME (pipeline.geometry.selenography)
    assert np.max(np.abs(geo.me_from_pa - me_from_pa_rotation(ephemeris="DE403"))) < 1e-13
    pose = geo.pose
    C = pose.center_km
    lat, lon, alt = xyz_to_latlon(C)
    avg = ref["camera_statistics_full_frame"]
    assert 110 < alt < 125
    assert lat == pytest.approx(avg["Latitude"]["Average"], abs=0.1)
    assert lon == pytest.approx(avg["Longitude"]["Average"], abs=0.1)
    # a nadir camera: boresight 0.33 deg (0297), 0.42 deg (0298) off nadir
    off = np.degrees(np.arccos(-pose.boresight_world @ C / np.linalg.norm(C)))
    assert 0.3 < off < 0.45
    sun = geo.sun_direction_me
    assert np.linalg.norm(sun) == pytest.approx(1.0)


@pytest.mark.parametrize("name", sorted(CUBES))
def test_full_frame_footprint_matches_isis_camstats(name):
    """Footprint of the whole scan on LOLA vs ISIS camstats (ShapeModel LOLA 128 ppd)."""
    from pipeline.geometry.dem import open_dem

    geo = read_cube_geometry(CUBES[name])
    cam = geo.camera(width=1012, height=1012)
    dem = open_dem(DEFAULT_DEM)
    latlon, _ = footprint(cam, geo.pose, dem=dem, n_edge=32)
    st = SUMMARY[f"{name}_crop.cub"]["camera_statistics_full_frame"]
    assert latlon[:, 0].min() == pytest.approx(st["Latitude"]["Minimum"], abs=0.01)
    assert latlon[:, 0].max() == pytest.approx(st["Latitude"]["Maximum"], abs=0.01)
    assert latlon[:, 1].min() == pytest.approx(st["Longitude"]["Minimum"], abs=0.01)
    assert latlon[:, 1].max() == pytest.approx(st["Longitude"]["Maximum"], abs=0.01)


def test_crop_footprint_matches_isis_polygon():
    """The cube's own Footprint polygon (footprintinit) vs our crop border on the sphere."""
    cube = CUBES["AS15-M-0297"]
    label = read_label(cube)
    poly = label["Polygon"]
    with open(cube, "rb") as fh:
        fh.seek(int(poly["StartByte"]) - 1)
        wkt = fh.read(int(poly["Bytes"])).decode()
    nums = np.array(wkt.split("(((")[1].split(")))")[0].replace(",", " ").split(), float)
    isis_lonlat = nums.reshape(-1, 2)
    geo = read_cube_geometry(cube)
    latlon, _ = footprint(geo.camera(), geo.pose, n_edge=5)
    ours = latlon[[5, 10, 15]][:, ::-1]  # three corners; ISIS starts its ring at (1, 1)
    assert np.max(np.abs(ours - isis_lonlat[[5, 10, 15]])) < 0.03


def _network():
    net = ISIS / "apollo_network"
    images = json.loads((net / "images.json").read_text())
    rows = list(csv.DictReader(open(net / "measures.csv")))
    cams = {}
    for isd_name, info in images.items():
        isd = json.loads((net / isd_name).read_text())
        label = {"IsisCube": {"AlphaCube": info["alpha_cube"],
                              "Instrument": {"StartTime": info["start_time"]}}}
        geo = geometry_from_isd(isd, label=label)
        cams[info["serial"]] = (isd_name, geo.camera(), geo.pose)
    return cams, rows


def _measures(rows, serial):
    uv = np.array([(float(r["sample"]) - 0.5, float(r["line"]) - 0.5) for r in rows
                   if r["serial"] == serial])
    X = np.array([(float(r["x_km"]), float(r["y_km"]), float(r["z_km"])) for r in rows
                  if r["serial"] == serial])
    return uv, X


def test_control_network_reprojection():
    """ISD cameras (a priori SPICE) project the network's ground points onto its measures.

    Measured (docs/isis-import.md): 39-52 px RMS (Sub4 pixels, 20 um) per image, dominated by a
    common 0.53-0.65 deg pointing bias of the a priori kernels; 5-16 px after a per-image
    3-angle pointing fit. A wrong axis convention gives about 4000 px.
    """
    cams, rows = _network()
    assert len(cams) == 7 and len(rows) == 969
    for serial, (name, cam, pose) in cams.items():
        uv, X = _measures(rows, serial)
        pr, front = project_world(cam, pose, X)
        assert front.all()
        rms = np.sqrt(np.mean(np.sum((pr - uv) ** 2, axis=1)))
        assert rms < 60.0, (name, rms)

        def resid(w, pose=pose, cam=cam, X=X, uv=uv):
            R = Rotation.from_rotvec(w).as_matrix() @ pose.R
            return (project_world(cam, Pose.from_center(R, pose.center_km), X)[0] - uv).ravel()

        sol = least_squares(resid, np.zeros(3))
        rms_fit = np.sqrt(np.mean(np.sum(sol.fun.reshape(-1, 2) ** 2, axis=1)))
        assert rms_fit < 20.0, (name, rms_fit)
        assert rms_fit < 0.5 * rms


def test_control_network_triangulation():
    """Intersect each point's measured rays (a priori ISD cameras) and reproject.

    This checks the camera model and the relative geometry without the network's ground
    coordinates: measured 2.47 px RMS over 969 measures (Sub4 pixels), as consistent as the
    network's own jigsaw residuals (2.0 px RMS per component, 2.9 px in 2-D).
    """
    cams, rows = _network()
    points = {}
    for r in rows:
        points.setdefault(r["point_id"], []).append(r)
    res = []
    for ms in points.values():
        A = np.zeros((3, 3))
        b = np.zeros(3)
        rays = []
        for m in ms:
            _, cam, pose = cams[m["serial"]]
            uv = np.array([[float(m["sample"]) - 0.5, float(m["line"]) - 0.5]])
            o, d = rays_world(cam, pose, uv)
            P = np.eye(3) - np.outer(d[0], d[0])
            A += P
            b += P @ o[0]
            rays.append((cam, pose, uv[0]))
        X = np.linalg.solve(A, b)
        for cam, pose, uv in rays:
            res.append(project_world(cam, pose, X[None])[0][0] - uv)
    res = np.array(res)
    assert len(res) == 969
    assert np.sqrt(np.mean(np.sum(res**2, axis=1))) < 3.5


def test_read_control_network_pvl(shared_data):
    from pipeline.io.isis import read_control_network

    points = read_control_network(shared_data / "isis_apollo_network" / "apolloNet.pvl")
    assert len(points) == 395
    assert sum(len(p["measures"]) for p in points) == 969
    radii = np.linalg.norm([p["adjusted_xyz_km"] for p in points], axis=1)
    assert np.all((radii > 1730) & (radii < 1745))
    # the derived CSV is exactly this network
    rows = list(csv.DictReader(open(ISIS / "apollo_network" / "measures.csv")))
    assert {r["point_id"] for r in rows} == {p["id"] for p in points}
