"""pipeline.geometry.ortho on a synthetic camera: the map grid against PROJ, the sampling
convention, the coverage of the footprint."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio.warp
from scipy.ndimage import map_coordinates

from pipeline.geometry.camera import FrameCamera, Pose, project_world
from pipeline.geometry.dem import lunar_geographic_crs
from pipeline.geometry.ortho import crs_of, map_grid_for, orthorectify
from pipeline.geometry.selenography import latlon_to_xyz


def _nadir(lat=-20.0, lon=150.0, alt=110.0, heading_deg=30.0):
    C = latlon_to_xyz(lat, lon, alt)
    down = -C / np.linalg.norm(C)
    north = np.array([0.0, 0.0, 1.0]) - down * down[2]
    north /= np.linalg.norm(north)
    east = np.cross(north, down)
    h = np.radians(heading_deg)  # the image's up (-y) turned from north towards east
    up_img = np.cos(h) * north + np.sin(h) * east
    x = np.cross(-up_img, down)  # +x right = (+y down) x (+z forward)
    R = np.vstack([x, -up_img, down])
    return Pose.from_center(R, C)


def test_grid_is_the_crs_of_proj():
    cam = FrameCamera(800, 600, 700.0, 700.0, 400.0, 300.0, k1=-0.05)
    pose = _nadir()
    grid = map_grid_for(cam, pose, cell_m=200.0)
    rows, cols = np.meshgrid([0, grid.shape[0] // 2, grid.shape[0] - 1],
                             [0, grid.shape[1] // 3, grid.shape[1] - 1], indexing="ij")
    lat, lon = grid.latlon(rows, cols)
    x = grid.x0_m + (cols + 0.5) * grid.cell_m
    y = grid.y0_m - (rows + 0.5) * grid.cell_m
    plon, plat = rasterio.warp.transform(crs_of(grid), lunar_geographic_crs(), x.ravel(),
                                         y.ravel())
    assert np.allclose(plat, lat.ravel(), atol=1e-9)
    assert np.allclose(plon, lon.ravel(), atol=1e-9)
    assert crs_of(grid).is_projected and "Moon" in crs_of(grid).to_wkt()


def test_each_cell_is_the_image_at_its_ground_point():
    cam = FrameCamera(800, 600, 700.0, 700.0, 400.0, 300.0, k1=-0.05, p1=1e-3)
    pose = _nadir()
    rng = np.random.default_rng(3)
    img = rng.random((600, 800)).astype(np.float32)
    grid = map_grid_for(cam, pose, cell_m=150.0)

    def relief(lat, lon):  # km, a smooth surface
        return 1.5 * np.sin(np.radians(lat) * 40) * np.cos(np.radians(lon) * 30)

    ortho = orthorectify(img, cam, pose, grid, height_km=relief, block_rows=37)
    assert ortho.shape == grid.shape and ortho.dtype == np.float32
    # the footprint's rectangle, turned by 30 deg in its bounding box: about 60 % of the cells
    assert 0.45 < np.isfinite(ortho).mean() < 0.8
    rr, cc = np.nonzero(np.isfinite(ortho))
    pick = rng.choice(len(rr), 200, replace=False)
    lat, lon = grid.latlon(rr[pick], cc[pick])
    uv, _ = project_world(cam, pose, latlon_to_xyz(lat, lon, relief(lat, lon)))
    # bilinear at the projected pixel (this project's centres are at +0.5)
    want = map_coordinates(img, [uv[:, 1] - 0.5, uv[:, 0] - 0.5], order=1)
    inside = np.all((uv > 1) & (uv < [799, 599]), axis=1)
    assert inside.sum() > 150
    assert np.allclose(ortho[rr[pick], cc[pick]][inside], want[inside], atol=1e-6)
    # without the relief the cells move: the heights are used
    flat = orthorectify(img, cam, pose, grid)
    assert np.nanmax(np.abs(flat - ortho)) > 0.3


def test_limb_or_bad_cell_is_refused():
    cam = FrameCamera(800, 600, 200.0, 200.0, 400.0, 300.0)  # 127 deg across: sees the limb
    with pytest.raises(ValueError, match="limb|meet the Moon"):
        map_grid_for(cam, _nadir(0.0, 0.0, 2000.0), cell_m=100.0)
    with pytest.raises(ValueError, match="positive"):
        map_grid_for(cam, _nadir(), cell_m=0.0)
