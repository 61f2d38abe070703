"""Stage heights on the real AS15-M-0297 geometry: catalogue craters projected with the SPICE
pose are placed back on the DEM and get the seed's IDW height comparison."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.catalogue.catalogue import load_catalogue
from pipeline.core.config import DEFAULT_DEM, resolve_resource
from pipeline.core.errors import ConfigError
from pipeline.geometry.camera import Pose, camera_from_sidecar, project_world
from pipeline.geometry.dem import open_dem
from pipeline.geometry.selenography import latlon_to_xyz
from pipeline.io.sidecar import load_sidecar
from pipeline.run.registry import load_settings
from pipeline.run.stage import StageContext
from pipeline.science.heights_comparison import heights_comparison
from stages.heights import Heights, HeightsConfig

REPO = Path(__file__).resolve().parents[2]
IMAGE = REPO / "sample_images" / "AS15-M-0297.png"


def _read(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("heights")
    sidecar = load_sidecar(IMAGE.with_suffix(".json"))
    truth = json.loads(IMAGE.with_name("AS15-M-0297.truth.json").read_text())
    camera = camera_from_sidecar(sidecar.camera, path=sidecar.path)
    pose = Pose.from_dict(truth)
    cat = load_catalogue()
    rows = cat.within_footprint(camera=camera, pose=pose, min_diameter_km=5.0)
    X = latlon_to_xyz(cat.column("lat_deg")[rows].astype(float),
                      cat.column("lon_deg")[rows].astype(float),
                      cat.column("h_km")[rows].astype(float))
    uv, front = project_world(camera, pose, X)
    inside = front & np.all((uv > 20) & (uv < 990), axis=1)
    rows, uv = rows[inside], uv[inside]
    assert len(rows) >= 10
    for name in ("detect", "identify", "resect"):
        (root / name).mkdir()
    with open(root / "detect" / "craters.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["u_px", "v_px", "a_px", "b_px", "angle_deg", "diameter_px", "diameter_km",
                    "confidence"])
        for (u, v), d in zip(uv, cat.column("diameter_km")[rows], strict=True):
            w.writerow([u, v, 10, 10, 0, 20, d, 0.9])
    ids = cat.column("id")[rows]
    with open(root / "identify" / "matches.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["detection", "catalogue_id", "inlier"])
        for i, cid in enumerate(ids[:-2]):  # the last two stay unmatched: "new" objects
            w.writerow([i, cid, 1])
    fix = {"schema": "selenofix.fix/1", "status": "fixed", "frame": "MOON_ME",
           "position_km": truth["position_km"],
           "cam_from_world_rotation": truth["cam_from_world_rotation"]}
    (root / "resect" / "fix.json").write_text(json.dumps(fix))
    return {"root": root, "rows": rows, "ids": ids, "cat": cat, "sidecar": sidecar}


def _run(scene, *, settings_overrides=(), **overrides):
    root = scene["root"]
    out = root / f"out-{len(list(root.glob('out-*')))}"
    out.mkdir()
    settings = load_settings(overrides=list(settings_overrides))
    ctx = StageContext(image_id="AS15-M-0297", image_path=IMAGE,
                       meta_path=IMAGE.with_suffix(".json"), sidecar=scene["sidecar"],
                       config=HeightsConfig(**overrides), settings=settings,
                       inputs={n: root / n for n in ("detect", "identify", "resect")}, out=out,
                       resources={"catalogue": resolve_resource(settings.catalogue.path),
                                  "dem": resolve_resource(settings.dem.path)})
    assert Heights().run(ctx) is None
    return out


def test_points_land_on_their_craters_and_heights_match_direct_computation(scene):
    out = _run(scene)
    rows = _read(out / "heights.csv")
    assert len(rows) == len(scene["rows"])
    cat, dem = scene["cat"], open_dem(DEFAULT_DEM)
    lat_c = cat.column("lat_deg")[scene["rows"]]
    lon_c = cat.column("lon_deg")[scene["rows"]]
    for r in rows:
        i = int(r["detection"])
        # the ray through the projected centre meets the DEM where the crater is
        assert abs(float(r["lat_deg"]) - lat_c[i]) < 0.01
        assert abs(float(r["lon_deg"]) - lon_c[i]) < 0.01
        assert r["kind"] == ("identified" if i < len(scene["rows"]) - 2 else "new")
        assert int(r["octant"]) == 6  # 20 S, 145 E: south, 90..180 E
        exclude = [int(scene["rows"][i])] if r["kind"] == "identified" else []
        direct = heights_comparison(float(r["lat_deg"]), float(r["lon_deg"]), cat, dem,
                                    radius_r=0.05, exclude=exclude,
                                    p_grid=np.round(np.arange(0.5, 6.126, 0.25), 6))
        assert float(r["h_idw_km"]) == pytest.approx(direct["H_N_km"], abs=2e-5)
        assert float(r["p"]) == pytest.approx(direct["P"])
        assert float(r["delta_km"]) == pytest.approx(direct["H_km"] - direct["H_N_km"],
                                                     abs=2e-5)
    octants = _read(out / "octants.csv")
    assert [int(o["octant"]) for o in octants] == [6]
    delta = np.array([float(r["h_dem_km"]) - float(r["h_idw_km"]) for r in rows])
    assert int(octants[0]["n_points"]) == len(rows)
    assert float(octants[0]["delta_km"]) == pytest.approx(delta.mean(), abs=2e-6)
    assert float(octants[0]["sigma_km"]) == pytest.approx(delta.std(ddof=1), abs=2e-6)
    assert float(octants[0]["P"]) == np.median([float(r["p"]) for r in rows])
    assert (out / "heights.png").stat().st_size > 1000


def test_fixed_power_and_cube_selection(scene):
    rows = _read(_run(scene, p=2.0, shape="cube") / "heights.csv")
    assert rows and all(float(r["p"]) == 2.0 for r in rows)


def test_no_fix_gives_empty_tables(scene):
    root = scene["root"]
    fix_path = root / "resect" / "fix.json"
    saved = fix_path.read_text()
    fix_path.write_text(json.dumps({"schema": "selenofix.fix/1", "status": "no_fix",
                                    "reason": "test"}))
    try:
        out = _run(scene)
    finally:
        fix_path.write_text(saved)
    assert _read(out / "heights.csv") == [] and _read(out / "octants.csv") == []


def test_preflight_refuses_a_power_grid_that_cannot_be_made():
    Heights.preflight(HeightsConfig(), None)  # the defaults: 23 powers
    with pytest.raises(ConfigError, match="heights.p_min/p_max/p_step: .* makes 5500000001 powers"):
        Heights.preflight(HeightsConfig(p_step=1e-9), None)


def test_a_radius_that_selects_too_many_objects_is_a_config_error(scene):
    with pytest.raises(ConfigError, match="heights.radius_r: .* over 4000"):
        _run(scene, radius_r=1.5)


def test_the_body_radius_reaches_the_placement_of_the_points(scene):
    """With ``body.radius_km`` 2 km larger, each ray meets the DEM (heights above that
    sphere) where :func:`intersect_dem` says for that radius, not the default's."""
    from pipeline.core.config import R_MOON_KM
    from pipeline.geometry.camera import intersect_dem, rays_world
    from pipeline.geometry.selenography import xyz_to_latlon
    from pipeline.io.stagefiles import read_craters

    radius = R_MOON_KM + 2.0
    rows = _read(_run(scene, settings_overrides=[f"body.radius_km={radius}"]) / "heights.csv")
    default = {r["detection"]: r for r in _read(_run(scene) / "heights.csv")}
    uv, _ = read_craters(scene["root"] / "detect" / "craters.csv")
    camera = camera_from_sidecar(scene["sidecar"].camera)
    truth = json.loads(IMAGE.with_name("AS15-M-0297.truth.json").read_text())
    det = [int(r["detection"]) for r in rows]
    o, d = rays_world(camera, Pose.from_dict(truth), uv[det])
    lat, lon, _ = xyz_to_latlon(intersect_dem(o, d, open_dem(DEFAULT_DEM), radius_km=radius))
    for r, la, lo in zip(rows, lat, lon, strict=True):
        assert float(r["lat_deg"]) == pytest.approx(la, abs=2e-6)
        assert float(r["lon_deg"]) == pytest.approx(lo, abs=2e-6)
    moved = [abs(float(r["lon_deg"]) - float(default[r["detection"]]["lon_deg"])) for r in rows
             if r["detection"] in default]
    assert moved and max(moved) > 1e-4
