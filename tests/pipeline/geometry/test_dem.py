"""Tests of pipeline.geometry.dem: synthetic rasters with known fields, and the real lunar DEMs."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import rasterio
import rasterio.warp
from affine import Affine
from rasterio.crs import CRS

from pipeline.core.config import DEFAULT_DEM
from pipeline.core.errors import InputError
from pipeline.geometry.dem import file_digest, lunar_geographic_crs, open_dem

R_M = 1737400.0
M_PER_DEG = np.pi * R_M / 180.0


def _write(path, z, *, crs, transform, nodata=None, dtype="float32", scale=None, offset=None):
    profile = dict(driver="GTiff", width=z.shape[1], height=z.shape[0], count=1, dtype=dtype,
                   crs=crs, transform=transform, nodata=nodata)
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(z.astype(dtype), 1)
        if scale is not None:
            dst.scales = (scale,)
            dst.offsets = (offset,)
    return path


def from_origin(west, north, xsize, ysize):
    """North-up geotransform (rasterio.transform.from_origin without its deprecation)."""
    return Affine(xsize, 0.0, west, 0.0, -ysize, north)


def _centres(n, start, step):
    return start + (np.arange(n) + 0.5) * step


# ------------------------------------------------------------------ synthetic
def test_lunar_crs_is_iau_2015():
    crs = lunar_geographic_crs()
    assert crs.to_string() == "IAU_2015:30100"
    assert crs.to_dict()["R"] == R_M


def test_bilinear_exact_on_linear_field(tmp_path):
    # regional geographic grid 10..30E, -10..10N at 0.5 deg; h = 1 + 0.02 lat - 0.03 lon (km)
    lat = _centres(40, 10.0, -0.5)
    lon = _centres(40, 10.0, 0.5)
    z = 1.0 + 0.02 * lat[:, None] - 0.03 * lon[None, :]
    f = _write(tmp_path / "lin.tif", z * 1000, crs=lunar_geographic_crs(),
               transform=from_origin(10.0, 10.0, 0.5, 0.5), dtype="float64")
    dem = open_dem(f)
    assert dem.geometry == "cylindrical" and dem.values == "height"
    rng = np.random.default_rng(0)
    qlat = rng.uniform(lat.min(), lat.max(), 5000)
    qlon = rng.uniform(lon.min(), lon.max(), 5000)
    np.testing.assert_allclose(dem.height_km(qlat, qlon), 1 + 0.02 * qlat - 0.03 * qlon,
                               atol=1e-6)
    # 0..360 input and 2-D shapes
    h = dem.height_km(np.full((2, 3), 0.1), np.full((2, 3), 20.1 + 360.0))
    assert h.shape == (2, 3)
    np.testing.assert_allclose(h, 1 + 0.002 - 0.603, atol=1e-6)
    # outside the footprint -> NaN; within half a pixel of the edge -> edge value
    assert np.isnan(dem.height_km(0.0, 35.0))
    assert np.isnan(dem.height_km(11.0, 20.0))
    assert dem.height_km(9.9, 20.0) == pytest.approx(1 + 0.02 * 9.75 - 0.6, abs=1e-6)
    g_lat, g_lon, g_z = dem.grid()
    np.testing.assert_allclose(g_lat, lat)
    np.testing.assert_allclose(g_lon, lon)
    np.testing.assert_allclose(g_z, z, atol=1e-6)


def _global_field(lat, lon):
    phi, lam = np.radians(lat), np.radians(lon)
    return 2.0 * np.cos(phi) * np.sin(lam) + 0.5 * np.sin(2 * phi) * np.cos(3 * lam)


def test_wrap_at_the_seam_and_both_longitude_conventions(tmp_path):
    step = 1.0
    lat = _centres(180, 90.0, -step)
    # the same field stored 0..360 (equirectangular, central meridian 180 like LDEM_4) ...
    lon360 = _centres(360, 0.0, step)
    z360 = _global_field(lat[:, None], lon360[None, :])
    f360 = _write(tmp_path / "g360.tif", z360 * 1000, crs=CRS.from_string("IAU_2015:30115"),
                  transform=from_origin(-180 * M_PER_DEG, 90 * M_PER_DEG,
                                        step * M_PER_DEG, step * M_PER_DEG))
    # ... and -180..180 (geographic)
    lon180 = _centres(360, -180.0, step)
    z180 = _global_field(lat[:, None], lon180[None, :])
    f180 = _write(tmp_path / "g180.tif", z180 * 1000, crs=lunar_geographic_crs(),
                  transform=from_origin(-180.0, 90.0, step, step))
    a, b = open_dem(f360), open_dem(f180)
    assert a._params["global"] and a._params["lon_left"] == 0.0
    rng = np.random.default_rng(1)
    qlat = rng.uniform(-89, 89, 20000)
    qlon = rng.uniform(-180, 180, 20000)
    ha, hb = a.height_km(qlat, qlon), b.height_km(qlat, qlon)
    np.testing.assert_allclose(ha, hb, atol=1e-6)
    # bilinear on a smooth field: error bounded by the curvature (~step^2)
    assert np.max(np.abs(ha - _global_field(qlat, qlon))) < 2e-3
    # the seam of the 0..360 grid: halfway between the last centre (359.5) and the first (0.5)
    mid = 0.5 * (z360[:, -1] + z360[:, 0])
    np.testing.assert_allclose(a.height_km(lat, 0.0), mid, atol=1e-6)
    np.testing.assert_allclose(a.height_km(lat, 360.0), mid, atol=1e-6)
    np.testing.assert_allclose(a.height_km(lat, -0.25), 0.75 * z360[:, -1] + 0.25 * z360[:, 0],
                               atol=1e-6)
    # and of the -180..180 grid at the dateline
    np.testing.assert_allclose(b.height_km(lat, 180.0), 0.5 * (z180[:, -1] + z180[:, 0]),
                               atol=1e-6)
    # no NaN anywhere on a complete global grid, poles included
    assert np.isfinite(a.height_km([90, -90, 89.9], [0, 123, 359.99])).all()
    g_lat, g_lon, g_z = a.grid()
    assert np.all(np.diff(g_lon) > 0) and g_lon[0] == -179.5
    np.testing.assert_allclose(g_z, z180, atol=1e-6)


def test_nodata_gives_nan(tmp_path):
    z = np.zeros((20, 40), dtype=np.int16)
    z[5, 7] = -32768
    f = _write(tmp_path / "nd.tif", z, crs=lunar_geographic_crs(),
               transform=from_origin(0.0, 10.0, 0.5, 0.5), nodata=-32768, dtype="int16")
    dem = open_dem(f)
    lat_c, lon_c = 10.0 - 5.5 * 0.5, 7.5 * 0.5
    assert np.isnan(dem.height_km(lat_c, lon_c))
    assert np.isnan(dem.height_km(lat_c + 0.2, lon_c + 0.2))  # a neighbour cell is nodata
    assert dem.height_km(lat_c, lon_c + 2.0) == 0.0
    assert np.isnan(dem.grid()[2][5, 7])
    assert np.isnan(dem.height_km(np.nan, 3.0))


def test_radius_raster_with_scale_and_offset(tmp_path):
    # like GLD100 / LDEM_4: radius (m) = DN * 0.5 + 1737400
    dn = np.arange(20 * 40, dtype=np.int16).reshape(20, 40) - 400
    f = _write(tmp_path / "radius.tif", dn, crs=lunar_geographic_crs(),
               transform=from_origin(0.0, 10.0, 0.5, 0.5), dtype="int16", scale=0.5,
               offset=1737400.0)
    dem = open_dem(f)
    assert dem.values == "radius"
    np.testing.assert_allclose(dem.grid()[2], dn * 0.5 / 1000.0, atol=1e-9)
    as_height = open_dem(f, kind="height")
    np.testing.assert_allclose(as_height.grid()[2], dn * 0.5 / 1000 + 1737.4, atol=1e-3)


@pytest.mark.parametrize("code", ["IAU_2015:30130", "IAU_2015:30135"])
def test_polar_stereographic_linear_field(tmp_path, code):
    # h = 0.3 + x/1000 km - 2 y/1000 km, 100 x 100 cells of 5 km centred on the pole
    px = 5000.0
    x = _centres(100, -250000.0, px)
    y = _centres(100, 250000.0, -px)
    z = 0.3 + x[None, :] / 1e6 - 2 * y[:, None] / 1e6
    f = _write(tmp_path / "polar.tif", z * 1000, crs=CRS.from_string(code),
               transform=from_origin(-250000.0, 250000.0, px, px), dtype="float64")
    dem = open_dem(f)
    assert dem.geometry == "polar"
    north = code.endswith("30130")
    rng = np.random.default_rng(2)
    qlat = rng.uniform(83, 90, 3000) * (1 if north else -1)
    qlon = rng.uniform(-180, 180, 3000)
    qx, qy = rasterio.warp.transform(lunar_geographic_crs(), dem.crs, qlon, qlat)  # PROJ
    qx, qy = np.array(qx), np.array(qy)
    inside = (np.abs(qx) < 247500) & (np.abs(qy) < 247500)
    h = dem.height_km(qlat, qlon)
    np.testing.assert_allclose(h[inside], (0.3 + qx / 1e6 - 2 * qy / 1e6)[inside], atol=1e-6)
    assert np.isnan(dem.height_km(-qlat[:5], qlon[:5])).all()  # the other hemisphere
    g_lat, g_lon, _ = dem.grid()
    assert g_lat.shape == (100, 100)
    np.testing.assert_allclose(dem.height_km(g_lat, g_lon), z, atol=1e-6)


def test_generic_projection_through_proj(tmp_path):
    # transverse Mercator (IAU_2015:30160): sampled through rasterio.warp
    px = 2000.0
    x = _centres(60, -60000.0, px)
    y = _centres(60, 60000.0, -px)
    z = 1.0 + 3 * x[None, :] / 1e6 + y[:, None] / 1e6
    f = _write(tmp_path / "tm.tif", z * 1000, crs=CRS.from_string("IAU_2015:30160"),
               transform=from_origin(-60000.0, 60000.0, px, px), dtype="float64")
    dem = open_dem(f)
    assert dem.geometry == "projected"
    g_lat, g_lon, _ = dem.grid()
    np.testing.assert_allclose(dem.height_km(g_lat, g_lon), z, atol=1e-6)


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        open_dem(tmp_path / "missing.tif")
    text = tmp_path / "notes.tif"
    text.write_text("not a raster")
    with pytest.raises(InputError, match="not a readable raster"):
        open_dem(text)
    earth = _write(tmp_path / "earth.tif", np.zeros((4, 4)), crs=CRS.from_epsg(4326),
                   transform=from_origin(0, 4, 1, 1))
    with pytest.raises(InputError, match="not lunar"):
        open_dem(earth)
    nocrs = _write(tmp_path / "nocrs.tif", np.zeros((4, 4)), crs=None,
                   transform=from_origin(0, 4, 1, 1))
    with pytest.raises(InputError, match="coordinate reference"):
        open_dem(nocrs)
    empty = _write(tmp_path / "empty.tif", np.full((4, 4), -1.0), crs=lunar_geographic_crs(),
                   transform=from_origin(0, 4, 1, 1), nodata=-1.0)
    with pytest.raises(InputError, match="no valid value"):
        open_dem(empty)
    with pytest.raises(ValueError, match="kind"):
        open_dem(empty, kind="slope")


def test_digest(tmp_path):
    f = _write(tmp_path / "d.tif", np.ones((4, 4)), crs=lunar_geographic_crs(),
               transform=from_origin(0, 4, 1, 1))
    assert open_dem(f).digest == hashlib.sha256(f.read_bytes()).hexdigest()
    assert file_digest([f, f]) != file_digest(f)


# ------------------------------------------------------------------ real data
@pytest.fixture(scope="module")
def ldem():
    return open_dem(DEFAULT_DEM)


def test_ldem4_known_values(ldem, repo_root):
    assert ldem.values == "radius" and ldem.geometry == "cylindrical"
    assert {p.name for p in ldem.files} == {"LDEM_4.LBL", "LDEM_4.IMG"}
    lat, lon, z = ldem.grid()
    assert z.shape == (720, 1440)
    i, j = np.unravel_index(np.nanargmax(z), z.shape)
    # label MAXIMUM = 21008 DN = 10504 m, at 5.375N 201.375E (PROVENANCE)
    assert z[i, j] == pytest.approx(10.504, abs=1e-6)
    assert (lat[i], lon[j] % 360) == (5.375, 201.375)
    i, j = np.unravel_index(np.nanargmin(z), z.shape)
    assert z[i, j] == pytest.approx(-8.8785, abs=1e-6)  # -17757 DN (PROVENANCE: -8878.5 m)
    assert lat[i] == pytest.approx(-70.4, abs=0.05)  # Antoniadi
    assert lon[j] % 360 == pytest.approx(187.6, abs=0.05)
    w = np.cos(np.radians(lat))[:, None] * np.ones_like(z)
    assert 1737.4 + np.sum(w * z) / np.sum(w) == pytest.approx(1737.152, abs=0.01)
    # sampled at the cell centre of the maximum, in both longitude conventions
    assert ldem.height_km(5.375, 201.375) == pytest.approx(10.504, abs=1e-6)
    assert ldem.height_km(5.375, -158.625) == pytest.approx(10.504, abs=1e-6)
    assert ldem.height_range_km == pytest.approx((-8.8785, 10.504), abs=1e-6)
    assert ldem.pixel_size_km == pytest.approx(7.58084, abs=1e-4)  # label MAP_SCALE 7580.84 m
    # the .IMG path opens through its label
    assert open_dem(repo_root / "data" / "dem" / "LDEM_4.IMG").digest == ldem.digest


def test_ldem4_matches_scipy_bilinear(ldem):
    """An independent bilinear interpolator (scipy) on the wrapped grid gives the same heights."""
    from scipy.interpolate import RegularGridInterpolator

    lat, lon, z = ldem.grid()
    lat_p = np.concatenate([[-90.0], lat[::-1], [90.0]])
    lon_p = np.concatenate([[lon[-1] - 360.0], lon, [lon[0] + 360.0]])
    z_p = np.concatenate([z[::-1, -1:], z[::-1], z[::-1, :1]], axis=1)
    z_p = np.concatenate([z_p[:1], z_p, z_p[-1:]], axis=0)
    rgi = RegularGridInterpolator((lat_p, lon_p), z_p)
    rng = np.random.default_rng(4)
    qlat = rng.uniform(-90, 90, 100000)
    qlon = rng.uniform(-180, 180, 100000)
    np.testing.assert_allclose(ldem.height_km(qlat, qlon + 360.0),
                               rgi(np.column_stack([qlat, qlon])), atol=1e-9)


def test_million_points_in_one_call(ldem):
    """A million points in one vectorised call (its speed is measured by bench/bench_dem.py,
    not asserted here: a timed test fails on a loaded machine, not on slow code)."""
    rng = np.random.default_rng(3)
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, 1_000_000)))
    lon = rng.uniform(0, 360, 1_000_000)
    h = ldem.height_km(lat, lon)
    assert h.shape == (1_000_000,)
    assert np.isfinite(h).all() and -9.0 < h.min() and h.max() < 10.6


def test_ldem4_vs_lola_geotiff(ldem, shared_data):
    other = open_dem(shared_data / "dem" / "lola_dem_global.tif")
    lat_a, lon_a, za = ldem.grid()
    lat_b, lon_b, zb = other.grid()
    np.testing.assert_allclose(lat_a, lat_b, atol=1e-9)
    np.testing.assert_allclose(lon_a, lon_b, atol=1e-9)
    d_m = (za - zb) * 1000
    assert abs(d_m.mean()) < 1.0
    assert np.sqrt(np.mean(d_m**2)) == pytest.approx(84.0, abs=2.0)  # PROVENANCE: rms 84 m


@pytest.mark.parametrize(("name", "band"), [("lola_dem_north.tif", (75, 85)),
                                            ("lola_dem_south.tif", (-85, -75))])
def test_polar_dems_agree_with_ldem4(ldem, shared_data, name, band):
    polar = open_dem(shared_data / "dem" / name)
    assert polar.geometry == "polar"
    assert polar.pixel_size_km == pytest.approx(1.6)
    lat, lon, z = polar.grid()
    sel = (lat > band[0]) & (lat < band[1])
    d_m = (z[sel] - ldem.height_km(lat[sel], lon[sel])) * 1000
    assert sel.sum() > 100000
    assert abs(d_m.mean()) < 20.0
    assert np.sqrt(np.mean(d_m**2)) < 300.0  # measured 144-153 m


@pytest.mark.parametrize(("name", "max_rms_m"), [("gld100_global_reduced.cub", 300.0),
                                                 ("ulcn2005_reduced.cub", 1500.0)])
def test_isis_radius_cubes_agree_with_ldem4(ldem, shared_data, name, max_rms_m):
    cube = open_dem(shared_data / "dem" / name)
    assert cube.values == "radius"
    lat, lon, z = cube.grid()
    lat2 = np.broadcast_to(lat[:, None], z.shape)
    lon2 = np.broadcast_to(lon[None, :], z.shape)
    ok = np.isfinite(z) & (np.abs(lat2) < 89.0)
    d_m = (z[ok] - ldem.height_km(lat2[ok], lon2[ok])) * 1000
    rms = np.sqrt(np.mean(d_m**2))
    print(f"{name}: mean {d_m.mean():.1f} m, rms {rms:.1f} m over {ok.sum()} cells")
    assert rms < max_rms_m  # measured: GLD100 about 190 m, ULCN2005 about 850 m
