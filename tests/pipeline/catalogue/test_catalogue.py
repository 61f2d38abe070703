"""Tests of pipeline.catalogue.catalogue: the shipped catalogue, selections, footprints, loading."""

from __future__ import annotations

import csv
import io
import json
from contextlib import redirect_stdout

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from pipeline.catalogue.catalogue import (
    DEFAULT_CATALOGUE,
    REQUIRED_COLUMNS,
    Catalogue,
    load_catalogue,
)
from pipeline.cli.main import main as cli_main
from pipeline.core.errors import InputError
from pipeline.geometry import selenography as sg

# Row counts of the source files, from ../shared/data/PROVENANCE.md (none is dropped).
PROVENANCE_ROWS = {"head2010": 5185, "lroc": 19335, "iau2015": 8620, "salamuniccar": 10907,
                   "wang2022": 21009}


@pytest.fixture(scope="module")
def shipped() -> Catalogue:
    return load_catalogue()


def _uniform_sphere(n, seed):
    rng = np.random.default_rng(seed)
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
    lon = rng.uniform(-180, 180, n)
    return lat, lon


def _brute(xyz, centre, r, shape):
    d = xyz - centre
    inside = np.max(np.abs(d), axis=1) <= r if shape == "cube" else np.sum(d * d, 1) <= r * r
    return np.flatnonzero(inside)


# ---------------------------------------------------------------- the shipped file
def test_shipped_columns_and_counts(shipped):
    t = shipped.table
    for c in (*REQUIRED_COLUMNS, "depth_km", "spread_km", "members"):
        assert c in t.column_names, c
    meta = shipped.metadata
    assert meta["schema"] == "selenofix.catalogue/1"
    assert meta["match"]["k"] == 0.25 and meta["match"]["max_diameter_ratio"] == 1.5
    assert all(len(s["sha256"]) == 64 for s in meta["sources"])
    assert len(meta["dem"]["sha256"]) == 64
    # every source row is in exactly one group, by its members
    members = t.column("members").combine_chunks()
    flat = pc.list_flatten(members)
    src = flat.field("source").to_numpy(zero_copy_only=False)
    counts = {s: int(np.sum(src == s)) for s in np.unique(src)}
    assert counts == PROVENANCE_ROWS == meta["counts"]["entries_in"]
    assert int(np.sum(shipped["n_sources"])) == len(src)
    assert meta["counts"]["rows"] == len(shipped)
    assert meta["counts"]["duplicates_merged"] == len(src) - len(shipped)
    pairs = set(zip(src, flat.field("source_id").to_numpy(zero_copy_only=False), strict=True))
    assert len(pairs) == len(src)  # no source entry in two groups
    # the representative is the first member, of the highest priority
    first = pc.list_element(members, 0)
    assert np.array_equal(first.field("source").to_numpy(zero_copy_only=False),
                          shipped["source"])
    assert len(shipped) == 51012  # measured (docs/catalogue.md); rebuild updates it
    mt = shipped.members_table()
    assert mt.num_rows == len(src) and set(mt.column_names) >= {"row", "id", "source",
                                                                 "offset_km"}
    row = mt.column("row").to_numpy()
    assert np.array_equal(np.bincount(row, minlength=len(shipped)), shipped["n_sources"])
    off = mt.column("offset_km").to_numpy()
    assert np.all(off <= shipped["spread_km"][row] + 1e-3)
    # every member lies within k = 0.25 mean diameters of the kept centre
    d_mean = 0.5 * (mt.column("diameter_km").to_numpy() + shipped["diameter_km"][row])
    assert np.all(off < 0.25 * d_mean * 1.0001)


def test_shipped_geometry_is_consistent(shipped):
    lat, lon, h = shipped["lat_deg"], shipped["lon_deg"], shipped["h_km"]
    assert np.all((lon >= -180) & (lon < 180)) and np.all(np.abs(lat) <= 90)
    xyz = sg.latlon_to_xyz(lat, lon, h.astype(float))
    np.testing.assert_allclose(shipped.xyz_km, xyz, atol=1e-3)  # float32 storage
    np.testing.assert_allclose(shipped["radius_km"], sg.R_MOON_KM + h, atol=1e-3)
    seed = np.column_stack([shipped["xi"], shipped["eta"], shipped["zeta"]])
    np.testing.assert_allclose(seed, sg.xyz_to_seed(xyz), atol=1e-6)
    assert np.array_equal(shipped["octant"], sg.octant(xyz))
    # LDEM_4 range (PROVENANCE: -8.88 .. +10.50 km)
    assert -9.0 < h.min() and h.max() < 10.6
    names = shipped["name"]
    i = int(np.flatnonzero(names == "Copernicus")[0])
    assert abs(lat[i] - 9.62) < 0.1 and abs(lon[i] - (339.92 - 360)) < 0.1
    assert -4.5 < h[i] < -2.5  # Copernicus floor, about 3.5 km below the sphere
    assert shipped["n_sources"][i] == 3
    assert len(set(names[names != ""])) == int(np.sum(names != ""))


# ---------------------------------------------------------------- selections
@pytest.mark.parametrize("shape", ["sphere", "cube"])
def test_select_equals_brute_force(shipped, shape):
    rng = np.random.default_rng(1)
    lat, lon = _uniform_sphere(150, 2)
    # awkward centres: the poles, the dateline from both sides, 0E, 360E
    lat = np.r_[lat, 90, -90, 89.99, -89.9, 0, 0, 35, -20, 60]
    lon = np.r_[lon, 0, 0, 123, -45, 180, -180, 179.999, -179.999, 360]
    radius = rng.choice([0.001, 0.01, 0.05, 0.2], lat.size)
    n_hit = 0
    for la, lo, r in zip(lat, lon, radius, strict=True):
        got = shipped.select(la, lo, r, shape=shape)
        centre = sg.latlon_to_xyz(la, lo)
        assert np.array_equal(got, _brute(shipped.xyz_km, centre, r * sg.R_MOON_KM, shape))
        n_hit += got.size > 0
    assert n_hit > 50  # the test does select things
    # km unit and height of the centre
    got = shipped.select(35.0, 100.0, 80.0, shape=shape, unit="km", h_km=-2.0)
    want = _brute(shipped.xyz_km, sg.latlon_to_xyz(35.0, 100.0, -2.0), 80.0, shape)
    assert np.array_equal(got, want) and got.size > 10
    got = shipped.select(35.0, 100.0, 0.05, shape=shape, unit="seed")
    want = _brute(shipped.xyz_km, sg.latlon_to_xyz(35.0, 100.0), 0.05 * 1738.1, shape)
    assert np.array_equal(got, want)


def test_select_on_synthetic_catalogue_near_poles_and_dateline():
    lat, lon = _uniform_sphere(20000, 3)
    h = np.random.default_rng(4).uniform(-5, 5, lat.size)
    cat = Catalogue.from_arrays(lat, lon, np.full(lat.size, 3.0), h_km=h)
    for la, lo in [(90, 0), (-90, 77), (0, 180), (10, -179.99), (-60, 179.99), (45, 45)]:
        for shape in ("sphere", "cube"):
            for r in (0.02, 0.1, 0.3):
                got = cat.select(la, lo, r, shape=shape)
                want = _brute(cat.xyz_km, sg.latlon_to_xyz(la, lo), r * sg.R_MOON_KM, shape)
                assert np.array_equal(got, want)
                assert got.size > 0 or r < 0.05


def test_cube_and_sphere_differ_at_the_corner():
    # a point at (d, d, d) from the centre: inside the cube of half-side d, outside its sphere
    c = sg.latlon_to_xyz(0.0, 0.0)
    d = 10.0
    e = 1e-6  # the lat/lon/h round trip of the fixture moves points by ~1e-12 km
    pts = c + np.array([[d - e, d - e, d - e], [d + 0.01, 0, 0], [0, 0, d - 0.01]])
    lat, lon, h = sg.xyz_to_latlon(pts)
    cat = Catalogue.from_arrays(lat, lon, np.ones(3), h_km=h)
    assert cat.select(0.0, 0.0, d, shape="cube", unit="km").tolist() == [0, 2]
    assert cat.select(0.0, 0.0, d, shape="sphere", unit="km").tolist() == [2]
    with pytest.raises(ValueError):
        cat.select(0.0, 0.0, 1.0, shape="ball")
    with pytest.raises(ValueError):
        cat.select(0.0, 0.0, -1.0)
    with pytest.raises(ValueError):
        cat.select(0.0, 0.0, 1.0, unit="m")
    with pytest.raises(ValueError):
        cat.select([0.0, 1.0], [0.0, 1.0], 1.0)


# ---------------------------------------------------------------- footprints
def _convex_inside(poly, xyz):
    """Independent test for a convex great-circle polygon: inside every edge's half-space."""
    v = sg.latlon_to_xyz(poly[:, 0], poly[:, 1], radius_km=1.0)
    normals = np.cross(v, np.roll(v, -1, axis=0))
    s = xyz @ normals.T
    front = xyz @ v.sum(axis=0) > 0  # not the antipodal polygon
    return front & (np.all(s > 0, axis=1) | np.all(s < 0, axis=1))


@pytest.mark.parametrize("poly", [
    [(-10, 170), (-10, -170), (10, -170), (10, 170)],          # across the dateline
    [(80, 0), (80, 90), (80, 180), (80, -90)],                 # around the north pole
    [(-30, 20), (-35, 40), (-50, 35), (-45, 15), (-35, 12)],   # a pentagon
])
def test_within_footprint_equals_convex_test(poly):
    poly = np.array(poly, dtype=float)
    lat, lon = _uniform_sphere(50000, 5)
    dia = np.random.default_rng(6).uniform(1, 50, lat.size)
    cat = Catalogue.from_arrays(lat, lon, dia, h_km=np.random.default_rng(7).uniform(-3, 3,
                                                                                    lat.size))
    inside = _convex_inside(poly, cat.xyz_km)
    got = cat.within_footprint(poly)
    assert np.array_equal(got, np.flatnonzero(inside)) and got.size > 20
    got = cat.within_footprint(poly[::-1], min_diameter_km=25.0)  # other orientation
    assert np.array_equal(got, np.flatnonzero(inside & (dia >= 25.0)))


def test_within_footprint_of_a_camera():
    from pipeline.geometry.camera import FrameCamera, Pose, project_world

    cam = FrameCamera(width=200, height=150, fx=300.0, fy=300.0, cx=100.0, cy=75.0)
    R = np.array([[0, 1, 0], [0, 0, -1], [-1, 0, 0]], dtype=float)  # looking down -x
    R = sg.me_from_pa_rotation() @ R.T  # tilt it a little, away from the axes
    pose = Pose.from_center(R.T, np.array([1850.0, 30.0, -20.0]))
    rng = np.random.default_rng(8)
    lat, lon = rng.uniform(-6, 6, 50000), rng.uniform(-6, 6, 50000)
    cat = Catalogue.from_arrays(lat, lon, np.full(lat.size, 2.0))
    got = cat.within_footprint(camera=cam, pose=pose)
    uv, front = project_world(cam, pose, cat.xyz_km)
    front &= np.sum((cat.xyz_km - pose.center_km) * cat.xyz_km, axis=1) < 0  # not occulted
    margin = 1.0  # px: edges are sampled at 16 points per side and joined by great circles
    ins = front & (uv[:, 0] > margin) & (uv[:, 0] < 200 - margin) & (uv[:, 1] > margin) & (
        uv[:, 1] < 150 - margin)
    out = ~front | (uv[:, 0] < -margin) | (uv[:, 0] > 200 + margin) | (uv[:, 1] < -margin) | (
        uv[:, 1] > 150 + margin)
    assert ins.sum() > 1000
    assert set(np.flatnonzero(ins)) <= set(got)
    assert not set(np.flatnonzero(out)) & set(got)


def test_within_footprint_rejects_bad_polygons(shipped):
    with pytest.raises(ValueError):
        shipped.within_footprint(np.zeros((2, 2)))
    with pytest.raises(ValueError):
        shipped.within_footprint([(0, 0), (0, 120), (0, -120)])  # a great circle
    with pytest.raises(ValueError):
        shipped.within_footprint([(0, 0), (95, 1), (1, 1)])
    with pytest.raises(ValueError):
        shipped.within_footprint()


def test_within_footprint_on_the_shipped_catalogue(shipped):
    # the Wang et al. tile is 90..120E, 30..60N: its dense small craters fill a box in it
    poly = np.array([(40, 100), (40, 110), (50, 110), (50, 100)], dtype=float)
    got = shipped.within_footprint(poly, min_diameter_km=1.0)
    want = _convex_inside(poly, shipped.xyz_km) & (shipped["diameter_km"] >= 1.0)
    assert np.array_equal(got, np.flatnonzero(want))
    assert np.sum(shipped["source"][got] == "wang2022") > 0.8 * got.size > 1500


# ---------------------------------------------------------------- loader
def test_loader_rejects_bad_files(tmp_path, shipped):
    with pytest.raises(InputError, match="not found"):
        load_catalogue(tmp_path / "missing.parquet")
    bad = tmp_path / "corrupt.parquet"
    bad.write_bytes(DEFAULT_CATALOGUE.read_bytes()[:5000])  # truncated
    with pytest.raises(InputError, match="Parquet"):
        load_catalogue(bad)
    bad.write_bytes(b"id,lat\n1,2\n")
    with pytest.raises(InputError, match="Parquet"):
        load_catalogue(bad)
    t = shipped.table.slice(0, 10)
    pq.write_table(t.drop_columns(["x_km"]), tmp_path / "nox.parquet")
    with pytest.raises(InputError, match="x_km"):
        load_catalogue(tmp_path / "nox.parquet")
    dup = pa.concat_tables([t, t])
    pq.write_table(dup, tmp_path / "dup.parquet")
    with pytest.raises(InputError, match="unique"):
        load_catalogue(tmp_path / "dup.parquet")
    other = t.replace_schema_metadata({"selenofix.catalogue": json.dumps({"schema": "x/9"})})
    pq.write_table(other, tmp_path / "other.parquet")
    with pytest.raises(InputError, match="schema"):
        load_catalogue(tmp_path / "other.parquet")
    pq.write_table(t, tmp_path / "ok.parquet")
    assert len(load_catalogue(tmp_path / "ok.parquet")) == 10


# ---------------------------------------------------------------- command line
def test_cli_select_csv_and_json(tmp_path):
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = cli_main(["catalogue", "select", "--lat", "9.62", "--lon", "-20.08", "--radius",
                       "60", "--unit", "km", "--shape", "cube"])
    assert rc == 0
    rows = list(csv.DictReader(io.StringIO(buf.getvalue())))
    assert "Copernicus" in [r["name"] for r in rows]
    assert all(float(r["distance_km"]) <= 60 * np.sqrt(3) for r in rows)
    # the regional correction applied to each row (0 but for LROC's): shown with the row
    assert all(float(r["shift_east_km"]) == 0 == float(r["shift_north_km"]) for r in rows
               if r["source"] != "lroc")
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = cli_main(["catalogue", "select", "--lat", "9.62", "--lon", "339.92", "--radius",
                       "0.02", "--unit", "R", "--format", "json", "--min-diameter-km", "20"])
    out = json.loads(buf.getvalue())
    assert rc == 0 and out["count"] == len(out["rows"]) >= 1
    assert all(r["diameter_km"] >= 20 and r["distance_km"] <= 0.02 * 1737.4 for r in out["rows"])
    assert cli_main(["catalogue", "select", "--lat", "0", "--lon", "0", "--radius", "1",
                     "--catalogue", str(tmp_path / "none.parquet")]) == 2
    assert cli_main(["catalogue", "select", "--lat", "91", "--lon", "0", "--radius", "1"]) == 2


def test_a_loaded_catalogue_is_shared_read_only_and_reread_when_its_file_changes(tmp_path):
    import os

    cat = Catalogue.from_arrays([0.0, 10.0, -5.0], [0.0, 20.0, 40.0], [5.0, 30.0, 8.0])
    path = tmp_path / "c.parquet"
    pq.write_table(cat.table, path)
    a = load_catalogue(path)
    assert load_catalogue(path) is a  # the same object: the stages share one read
    with pytest.raises(ValueError, match="read-only"):
        a.xyz_km[0, 0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        a.column("diameter_km")[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        a.column("id")[0] = "x"
    # the file rewritten (another catalogue, a later modification time): read again
    pq.write_table(Catalogue.from_arrays([1.0], [2.0], [3.0]).table, path)
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    b = load_catalogue(path)
    assert b is not a and len(b) == 1 and len(a) == 3


def test_rows_of_ids(shipped):
    ids = shipped.column("id")
    pick = np.array([5, 0, len(ids) - 1, 5])
    rows = shipped.rows_of_ids(list(ids[pick]) + ["no such crater"])
    assert rows.dtype == np.int64 and rows.tolist() == [*pick.tolist(), -1]
    assert shipped.rows_of_ids([]).shape == (0,)
