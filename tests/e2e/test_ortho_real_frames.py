"""``selenofix ortho`` on real Apollo 15 frames: a lunar GeoTIFF, and the orthos of two
consecutive fixed frames line up in their overlap (measured by phase correlation)."""

from __future__ import annotations

import json

import numpy as np
import rasterio

from pipeline.cli.main import main as cli
from pipeline.core.config import DEFAULT_DEM
from pipeline.geometry.camera import Pose, camera_from_sidecar
from pipeline.geometry.dem import open_dem
from pipeline.geometry.ortho import map_grid_for, orthorectify, overlap_shift
from pipeline.io.imageio import read_image


def _frame(repo_root, runs, iid, pose_from="fix"):
    side = json.loads((repo_root / "sample_images" / f"{iid}.json").read_text())
    doc = json.loads((runs / iid / "fix.json").read_text() if pose_from == "fix" else
                     (repo_root / "sample_images" / f"{iid}.truth.json").read_text())
    pose = Pose.from_center(np.array(doc["cam_from_world_rotation"], float),
                            np.array(doc["position_km"], float))
    img, _ = read_image(repo_root / "sample_images" / f"{iid}.png")
    return camera_from_sidecar(side["camera"]), pose, img.astype(np.float32)


def test_ortho_geotiff_and_two_frames_line_up(two_fixed_runs, repo_root, tmp_path):
    runs = two_fixed_runs
    assert cli(["ortho", str(runs)]) == 0
    with rasterio.open(runs / "AS15-M-0297" / "ortho.tif") as ds:
        fix = json.loads((runs / "AS15-M-0297" / "fix.json").read_text())
        assert ds.crs.is_projected and "Moon" in ds.crs.to_wkt()
        assert abs(ds.transform.a - fix["gsd_nadir_km"] * 1000.0) < 1e-6
        assert ds.tags()["image_id"] == "AS15-M-0297"
        a = ds.read(1)
        assert 0.4 < np.isfinite(a).mean() < 0.8  # the frame, turned in its bounding box
    # 0298 onto 0297's grid, each with its fix: the fixes agree to a fraction of a cell
    # (measured 0.34 cells of 176 m, response 0.92); with the SPICE poses 1.9 cells (0.31)
    dem = open_dem(DEFAULT_DEM)
    out = {}
    for pose_from in ("fix", "spice"):
        ca, pa, ia = _frame(repo_root, runs, "AS15-M-0297", pose_from)
        cb, pb, ib = _frame(repo_root, runs, "AS15-M-0298", pose_from)
        grid = map_grid_for(ca, pa, cell_m=176.0)
        dx, dy, resp = overlap_shift(orthorectify(ia, ca, pa, grid, height_km=dem.height_km),
                                     orthorectify(ib, cb, pb, grid, height_km=dem.height_km))
        out[pose_from] = (float(np.hypot(dx, dy)), resp)
    shift, resp = out["fix"]
    assert shift < 0.7 and resp > 0.6, out
    assert out["spice"][0] > 2 * shift, out
    # bad input: nothing fixed, or both --sphere and --dem
    lost = tmp_path / "X"
    lost.mkdir()
    (lost / "fix.json").write_text(json.dumps({"status": "no_fix", "reason": "integrity"}))
    assert cli(["ortho", str(lost)]) == 2
    assert cli(["ortho", str(runs), "--sphere", "--dem", "x.tif"]) == 2
