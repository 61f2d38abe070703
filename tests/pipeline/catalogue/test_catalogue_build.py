"""Tests of pipeline.catalogue.build: reading the sources, cross-matching, merging, writing."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.catalogue import build as cb
from pipeline.catalogue.catalogue import DEFAULT_CATALOGUE, load_catalogue
from pipeline.catalogue.regional_offsets import east_north_km, shift_latlon
from pipeline.cli.main import main as cli_main
from pipeline.core.errors import InputError
from pipeline.geometry import selenography as sg
from pipeline.geometry.dem import open_dem

REPO = Path(__file__).resolve().parents[3]
DEM = REPO / "data" / "dem" / "LDEM_4.LBL"


def _offset(lat, lon, km, azimuth_deg):
    """The point ``km`` away from (lat, lon) along the great circle of the given azimuth."""
    a = km / sg.R_MOON_KM
    p, az = np.radians(lat), np.radians(azimuth_deg)
    lat2 = np.arcsin(np.sin(p) * np.cos(a) + np.cos(p) * np.sin(a) * np.cos(az))
    lon2 = np.radians(lon) + np.arctan2(np.sin(az) * np.sin(a) * np.cos(p),
                                        np.cos(a) - np.sin(p) * np.sin(lat2))
    return float(np.degrees(lat2)), float(sg.wrap_lon_deg(np.degrees(lon2)))


# ---------------------------------------------------------------- cross_match
def test_cross_match_merges_duplicates_and_keeps_neighbours_apart():
    rows = []  # (lat, lon, D, source, expected group)
    # a crater seen by three sources with small offsets and diameter errors -> one group
    rows += [(10, 20, 40, "a", 0)]
    rows += [(*_offset(10, 20, 3.0, 45), 42, "b", 0), (*_offset(10, 20, 5.0, 200), 37, "c", 0)]
    # across the dateline: -179.95 and 179.98 are 0.07 deg apart
    rows += [(-30, -179.95, 30, "a", 1), (-30.01, 179.98, 31, "b", 1)]
    # a neighbour 0.4 D away (same size, other source): a different crater
    rows += [(0, 0, 50, "a", 2), (*_offset(0, 0, 20.0, 90), 50, "b", 3)]
    # a small crater nested on a big one's centre (ratio 5): different craters
    rows += [(40, -60, 50, "a", 4), (40, -60, 10, "b", 5)]
    # the same source twice, close and alike: never merged
    rows += [(-50, 100, 20, "a", 6), (*_offset(-50, 100, 2.0, 10), 20, "a", 7)]
    # the best of two candidates of one source wins, the other stays alone
    rows += [(60, 5, 10, "a", 8), (*_offset(60, 5, 0.5, 0), 10, "b", 8),
             (*_offset(60, 5, 1.5, 180), 10, "b", 9)]
    # near the pole
    rows += [(89.9, 0, 30, "a", 10), (89.9, 180, 29, "c", 10)]
    lat, lon, d, src, want = (np.array(x) for x in zip(*rows, strict=True))
    got = cb.cross_match(lat, lon, d, src)
    # same partition as expected (labels may be numbered differently)
    assert len(set(zip(got, want, strict=True))) == len(set(want)) == len(set(got))


def test_cross_match_complete_linkage_breaks_chains():
    # x - y and y - z match (0.2 D apart) but x - z (0.4 D) does not: no group of three
    d = 100.0
    lat = np.zeros(3)
    lon = np.array([0.0, _offset(0, 0, 20.0, 90)[1], _offset(0, 0, 40.0, 90)[1]])
    got = cb.cross_match(lat, lon, np.full(3, d), np.array(["x", "y", "z"]))
    assert len(set(got)) == 2 and got[0] != got[2]
    # thresholds are honoured: with k = 0.45 the three are one crater
    got = cb.cross_match(lat, lon, np.full(3, d), np.array(["x", "y", "z"]), k=0.45)
    assert len(set(got)) == 1
    # the diameter-ratio bound
    got = cb.cross_match(np.zeros(2), np.zeros(2), np.array([10.0, 16.0]), np.array(["x", "y"]))
    assert got[0] != got[1]
    got = cb.cross_match(np.zeros(2), np.zeros(2), np.array([10.0, 14.0]), np.array(["x", "y"]))
    assert got[0] == got[1]
    with pytest.raises(ValueError):
        cb.cross_match(np.zeros(2), np.zeros(3), np.ones(2), np.array(["x", "y"]))
    with pytest.raises(ValueError):
        cb.cross_match(np.zeros(2), np.zeros(2), np.array([1.0, -1.0]), np.array(["x", "y"]))


# ---------------------------------------------------------------- sources on disk
def _write_sources(folder: Path) -> Path:
    """Small source files in each real layout (names, quirks) with known duplicates."""
    folder.mkdir(parents=True, exist_ok=True)
    c1 = (-43.3, -11.2)  # a Tycho-like crater seen by head, salamuniccar, iau
    s1 = _offset(*c1, 2.0, 30)
    i1 = _offset(*c1, 3.0, 250)
    c2 = (35.97, 102.86)  # a Giordano-Bruno-like one seen by wang, head, lroc
    h2 = _offset(*c2, 1.5, 100)
    l2 = _offset(*c2, 1.0, 300)
    far = _offset(*c1, 40.0, 90)  # 0.5 D from c1: a different crater
    # Head: CR line endings only
    (folder / "HeadCraters.csv").write_bytes(
        ("Lon,Lat,Diam_km\r" + f"{c1[1]},{c1[0]},82.0\r" + f"{h2[1]},{h2[0]},21.0\r"
         + f"{far[1]},{far[0]},80.0\r").encode())
    # LROC: two index columns, the first unnamed
    (folder / "LROCCraters.csv").write_text(
        ",Unnamed: 0,Diameter (km),Long,Lat,tag\n" + f"0,0,19.0,{l2[1]},{l2[0]},standard\n"
        + "1,1,6.0,-150.0,-20.0,?\n")
    # IAU: longitudes 0..360 east, names
    (folder / "iau_moon_craters_2015.csv").write_text(
        "name,clean_name,code,diameter,center_lat,center_lon,approvaldt,center_lon_e180\n"
        + f"Tycho,Tycho,AA,85.3,{i1[0]},{i1[1] % 360},1935-01-01,{i1[1]}\n"
        + "Lonely,Lonely,AA,12.0,5.0,200.0,1935-01-01,-160.0\n"
        + "Broken,Broken,AA,,5.0,200.0,1935-01-01,-160.0\n")
    # Salamuniccar: a pandas index column without a header name, lon 0..360
    (folder / "salamuniccar_merged_pdsimage.csv").write_text(
        "name,lat0,lon0,diameter,type,radius,index\n"
        + f"0,Tycho,{s1[0]},{s1[1] % 360},84.0,0.0,42.0,0\n")
    # Wang: metres, depth
    (folder / "wang2022_LU1319381_90-120E_30-60N.csv").write_text(
        "ID,Longitude,Latitude,Diameter_m,Depth_m,Source,Source_lon,Soure_lat,Source_dia,radius\n"
        + f"978118,{c2[1]},{c2[0]},21728.8,2500.0,0,0,0,0,10864.4\n"
        + "978119,110.0,40.0,1500.0,150.0,0,0,0,0,750.0\n")
    return folder


def test_read_source_layouts(tmp_path):
    folder = _write_sources(tmp_path / "src")
    head = cb.read_source(folder / "HeadCraters.csv", cb.SOURCE_SPECS["head2010"])
    assert head["lat_deg"].size == 3 and head["source_id"].tolist() == ["0", "1", "2"]
    iau = cb.read_source(folder / "iau_moon_craters_2015.csv", cb.SOURCE_SPECS["iau2015"])
    assert iau["n_read"] == 3 and iau["n_dropped"] == 1  # "Broken" has no diameter
    assert iau["lon_deg"][1] == pytest.approx(-160.0) and iau["name"][0] == "Tycho"
    sal = cb.read_source(folder / "salamuniccar_merged_pdsimage.csv",
                         cb.SOURCE_SPECS["salamuniccar"])
    assert sal["source_id"].tolist() == ["0"] and sal["name"].tolist() == ["Tycho"]
    assert -180 <= sal["lon_deg"][0] < 0
    wang = cb.read_source(folder / "wang2022_LU1319381_90-120E_30-60N.csv",
                          cb.SOURCE_SPECS["wang2022"])
    np.testing.assert_allclose(wang["diameter_km"], [21.7288, 1.5])
    np.testing.assert_allclose(wang["depth_km"], [2.5, 0.15])
    # user mistakes
    with pytest.raises(InputError, match="not found"):
        cb.read_source(folder / "nope.csv", cb.SOURCE_SPECS["head2010"])
    with pytest.raises(InputError, match="missing column"):
        cb.read_source(folder / "LROCCraters.csv", cb.SOURCE_SPECS["head2010"])
    (folder / "dup.csv").write_text("ID,Longitude,Latitude,Diameter_m,Depth_m\n1,0,0,5,1\n"
                                    "1,1,1,5,1\n")
    with pytest.raises(InputError, match="unique"):
        cb.read_source(folder / "dup.csv", cb.SOURCE_SPECS["wang2022"])
    (folder / "bin.csv").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError):
        cb.read_source(folder / "bin.csv", cb.SOURCE_SPECS["head2010"])
    with pytest.raises(InputError, match="unknown source"):
        cb.find_sources(folder, kinds=["head2010", "robbins"])


def test_build_merges_known_duplicates(tmp_path):
    folder = _write_sources(tmp_path / "src")
    dem = open_dem(DEM)
    table = cb.build_catalogue(cb.find_sources(folder), dem, command="test")
    rows = table.drop_columns(["members"]).to_pylist()
    members = table.column("members").to_pylist()
    # 3 + 2 + 2 + 1 + 2 = 10 valid entries; duplicates: tycho x3, bruno x3 -> 6 rows
    assert len(rows) == 6
    by_id = {r["id"]: (r, m) for r, m in zip(rows, members, strict=True)}
    tycho, tm = by_id["head2010:0"]
    assert tycho["name"] == "Tycho" and tycho["n_sources"] == 3
    assert sorted(m["source"] for m in tm) == ["head2010", "iau2015", "salamuniccar"]
    assert tycho["diameter_km"] == 82.0  # the priority member's (head) diameter and position
    assert tycho["lat_deg"] == -43.3 and tycho["lon_deg"] == -11.2
    assert tycho["spread_km"] == pytest.approx(3.0, abs=1e-3)
    bruno, bm = by_id["wang2022:978118"]
    assert [m["source"] for m in bm] == ["wang2022", "head2010", "lroc"]  # priority order
    assert bruno["depth_km"] == pytest.approx(2.5) and bruno["name"] == ""
    assert {"head2010:2", "iau2015:Lonely", "lroc:1", "wang2022:978119"} <= set(by_id)
    assert by_id["iau2015:Lonely"][0]["lon_deg"] == pytest.approx(-160.0)
    # heights and coordinates
    h = dem.height_km(tycho["lat_deg"], tycho["lon_deg"])
    assert tycho["h_km"] == pytest.approx(h, abs=1e-6)
    xyz = sg.latlon_to_xyz(tycho["lat_deg"], tycho["lon_deg"], h)
    np.testing.assert_allclose([tycho["x_km"], tycho["y_km"], tycho["z_km"]], xyz, atol=1e-3)
    np.testing.assert_allclose([tycho["xi"], tycho["eta"], tycho["zeta"]],
                               xyz[[1, 2, 0]] / 1738.1, atol=1e-6)
    assert tycho["octant"] == 8  # south, lon -90..0
    # provenance
    meta = json.loads(table.schema.metadata[cb.METADATA_KEY.encode()])
    assert meta["counts"]["duplicates_merged"] == 4 and meta["command"] == "test"
    sha = {s["source"]: s["sha256"] for s in meta["sources"]}
    assert sha["head2010"] == cb.sha256_file(folder / "HeadCraters.csv")
    assert meta["dem"]["sha256"] == dem.digest
    # round trip through the file
    out = cb.write_catalogue(table, tmp_path / "out" / "cat.parquet")
    cat = load_catalogue(out)
    assert len(cat) == 6 and cat.metadata["schema"] == "selenofix.catalogue/1"
    assert pq.ParquetFile(out).metadata.row_group(0).column(0).compression == "ZSTD"


def test_cli_build(tmp_path):
    folder = _write_sources(tmp_path / "src")
    out = tmp_path / "u.parquet"
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = cli_main(["catalogue", "build", "--sources", str(folder), "--dem", str(DEM),
                       "--out", str(out)])
    assert rc == 0 and json.loads(buf.getvalue())["rows"] == 6
    assert "catalogue build" in load_catalogue(out).metadata["command"]
    assert cli_main(["catalogue", "build", "--sources", str(tmp_path / "none"), "--dem",
                     str(DEM), "--out", str(out)]) == 2
    (folder / "HeadCraters.csv").unlink()
    assert cli_main(["catalogue", "build", "--sources", str(folder), "--dem", str(DEM),
                     "--out", str(out)]) == 2


def test_rebuild_from_shared_sources_matches_shipped_file(shared_data):
    sources = cb.find_sources(shared_data / "catalogues")
    table = cb.build_catalogue(sources, open_dem(DEM))
    shipped = pq.read_table(DEFAULT_CATALOGUE)
    assert table.schema.remove_metadata() == shipped.schema.remove_metadata()
    for c in table.column_names[:-1]:  # NaN depths: compare as arrays
        a, b = (t.column(c).to_numpy(zero_copy_only=False) for t in (table, shipped))
        if a.dtype.kind == "f":
            # to the last bits: another CPU's rounding of a sum moved a latitude of 0 to
            # 4e-19 deg (session 10's machine); 1e-12 is 3e-11 km
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True,
                                       err_msg=c)
        else:
            assert np.array_equal(a, b), c
    assert table.column("members").to_pylist() == shipped.column("members").to_pylist()
    meta = json.loads(shipped.schema.metadata[cb.METADATA_KEY.encode()])
    assert {s["source"]: s["sha256"] for s in meta["sources"]} == {
        k: cb.sha256_file(p) for k, p in sources.items()}


def test_regional_correction_removes_a_source_offset_over_a_region():
    # 2000 craters seen by LROC and IAU; LROC lies 0.4 km west over 120-180 E: the field is
    # estimated from the shared craters and removed from every LROC entry, in the region only
    rng = np.random.default_rng(7)
    n = 2000
    lat = np.degrees(np.arcsin(rng.uniform(-0.8, 0.8, n)))
    lon = rng.uniform(-180.0, 180.0, n)
    d = rng.uniform(6.0, 18.0, n)
    west = np.where((lon > 120.0) & (lon < 180.0), -0.4, 0.0)
    e_iau, e_lroc = (rng.normal(size=(n, 2)) * 0.1 for _ in range(2))
    lat_i, lon_i = shift_latlon(lat, lon, e_iau)
    lat_l, lon_l = shift_latlon(lat, lon, e_lroc + np.column_stack([west, np.zeros(n)]))
    src = np.array(["lroc"] * n + ["iau2015"] * n)
    cat = {"lat_deg": np.r_[lat_l, lat_i], "lon_deg": np.r_[lon_l, lon_i],
           "diameter_km": np.r_[d, d]}
    labels = np.r_[np.arange(n), np.arange(n)]
    fld, info = cb.source_offset_field(cat, src, labels, "lroc", ["iau2015", "salamuniccar"])
    assert info["references"] == ["iau2015"] and info["n_obs"] == n
    assert info["model"]["east"]["prior_sd_km"] > 0
    got, _ = fld(lat_l, lon_l)
    inner = (lon > 130) & (lon < 170)
    far = (lon > -150) & (lon < 110)
    assert np.median(got[inner, 0]) == pytest.approx(0.4, abs=0.05)
    assert abs(np.median(got[far, 0])) < 0.03 and np.all(np.abs(got[:, 1]) < 0.05)
    # the corrected LROC positions agree with the truth to the noise
    fixed = shift_latlon(lat_l, lon_l, got)
    res = east_north_km(lat, lon, *fixed)
    assert np.sqrt(np.mean(res[inner] ** 2)) < 0.15  # km, against 0.4 km before


def test_cli_build_without_regional_correction(tmp_path):
    folder = _write_sources(tmp_path / "src")
    out = tmp_path / "u.parquet"
    with redirect_stdout(io.StringIO()):
        assert cli_main(["catalogue", "build", "--sources", str(folder), "--dem", str(DEM),
                         "--out", str(out), "--no-regional-correction"]) == 0
    cat = load_catalogue(out)
    assert cat.metadata["regional_correction"] == {}
    assert "--no-regional-correction" in cat.metadata["command"]
    assert np.all(cat.column("shift_east_km") == 0) and np.all(cat.column("shift_north_km") == 0)
    # with it (the default), one LROC/Wang pair is too little to estimate a field from (its
    # noise is the pairs' spread)
    with redirect_stdout(io.StringIO()):
        assert cli_main(["catalogue", "build", "--sources", str(folder), "--dem", str(DEM),
                         "--out", str(out)]) == 0
    meta = load_catalogue(out).metadata["regional_correction"]["lroc"]
    assert meta["n_obs"] == 0 and meta["references"] == []
    assert meta["model"]["east"]["prior_sd_km"] == 0 and meta["model"]["east"]["mean_km"] == 0
