"""pipeline.simulate.simulate and `selenofix simulate`: poses, truth, reproducibility, CLI."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from pipeline.core.config import DEFAULT_DEM
from pipeline.core.errors import InputError
from pipeline.geometry.camera import project_world
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz
from pipeline.simulate import simulate as sim

SMALL = sim.SimConfig(width=96, height=96, fov_deg=30.0)


def test_nadir_pose_looks_at_the_target_from_altitude():
    sc = sim.Scene(lat_deg=20.0, lon_deg=-30.0, alt_km=100.0)
    pose = sim.scene_pose(sc)
    C = pose.center_km
    assert np.linalg.norm(C) == pytest.approx(R_MOON_KM + 100.0)
    target = latlon_to_xyz(20.0, -30.0)
    uv, front = project_world(sim.make_camera(SMALL), pose, target[None])
    assert front[0] and uv[0] == pytest.approx([48.0, 48.0], abs=1e-6)
    north = latlon_to_xyz(20.1, -30.0)
    uv_n, _ = project_world(sim.make_camera(SMALL), pose, north[None])
    assert uv_n[0, 1] < 48.0 and abs(uv_n[0, 0] - 48.0) < 1e-6          # north is up


@pytest.mark.parametrize("off_nadir", [15.0, 40.0])
def test_oblique_pose_has_the_requested_off_nadir_angle(off_nadir):
    sc = sim.Scene(lat_deg=-10.0, lon_deg=100.0, alt_km=80.0, off_nadir_deg=off_nadir,
                   look_azimuth_deg=90.0)
    pose = sim.scene_pose(sc)
    C = pose.center_km
    nadir = -C / np.linalg.norm(C)
    angle = math.degrees(math.acos(pose.boresight_world @ nadir))
    assert angle == pytest.approx(off_nadir, abs=1e-6)
    assert np.linalg.norm(C) == pytest.approx(R_MOON_KM + 80.0)
    uv, _ = project_world(sim.make_camera(SMALL), pose, latlon_to_xyz(-10.0, 100.0)[None])
    assert uv[0] == pytest.approx([48.0, 48.0], abs=1e-6)
    with pytest.raises(InputError):
        sim.scene_pose(sim.Scene(0.0, 0.0, 100.0, off_nadir_deg=85.0))


def test_sun_direction_elevation_and_azimuth():
    s = sim.sun_direction(30.0, 40.0, 25.0, 90.0)
    up, north, east = sim.local_axes(30.0, 40.0)
    assert math.degrees(math.asin(s @ up)) == pytest.approx(25.0)
    assert s @ north == pytest.approx(0.0, abs=1e-12) and s @ east > 0


@pytest.fixture(scope="module")
def rendered():
    sc = sim.Scene(lat_deg=-22.0, lon_deg=15.5, alt_km=60.0, sun_elevation_deg=20.0,
                   sun_azimuth_deg=120.0, seed=5, image_id="T-0001")
    cfg = sim.SimConfig(width=128, height=128, fov_deg=50.0)
    return sc, cfg, sim.render_scene(sc, cfg)


def test_render_outputs_and_truth(rendered, tmp_path):
    from pipeline.io.sidecar import load_sidecar

    sc, cfg, r = rendered
    assert r.image.shape == (128, 128) and r.image.dtype == np.uint8
    assert r.image.std() > 10                                   # a textured picture
    paths = sim.write_rendering(r, tmp_path)
    side = load_sidecar(paths["sidecar"])
    assert side.image_id == "T-0001"
    err = np.linalg.norm(side.prior.position_km - r.pose.center_km)
    assert 0 < err < 6 * cfg.prior_position_sigma_km            # perturbed, within reason
    truth = json.loads(paths["truth"].read_text())
    assert truth["schema"] == sim.TRUTH_SCHEMA
    assert truth["sun"]["elevation_deg_at_target"] == pytest.approx(20.0)
    vis = [c for c in truth["craters"] if c["visible"]]
    assert vis, "a 128 px view of the highlands at 60 km shows catalogue craters"
    # every visible crater's ellipse centre projects near its catalogue centre
    for c in vis:
        assert abs(c["ellipse_u_px"] - c["u_px"]) < 0.05 * c["diameter_px"] + 0.5
    import csv

    with open(paths["hidden"]) as f:
        hidden = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
    assert len(hidden) == truth["hidden_craters_in_image"]
    assert hidden and all(0 <= h["u_px"] < 128 and 0 <= h["v_px"] < 128 for h in hidden)
    gsd = truth["gsd_km"]["median"]
    ratio = np.median([h["diameter_px"] * gsd / h["diameter_km"] for h in hidden])
    assert ratio == pytest.approx(1.0, rel=0.1)
    lines = paths["craters"].read_text().splitlines()
    assert lines[0].split(",") == list(sim.TRUTH_COLUMNS) and len(lines) == len(r.craters) + 1


def test_truth_ellipses_land_on_the_rendered_rims(rendered):
    _, _, r = rendered
    off = sim.rim_locus_offsets(r, min_diameter_px=8.0)
    assert len(off) >= 2
    d = np.hypot([o["du_px"] for o in off], [o["dv_px"] for o in off])
    assert np.median(d) < 0.3


def test_same_seed_same_bytes_and_other_seed_differs(tmp_path):
    sc = sim.Scene(lat_deg=5.0, lon_deg=-10.0, alt_km=40.0, seed=11, image_id="R")
    a = sim.write_rendering(sim.render_scene(sc, SMALL), tmp_path / "a")
    b = sim.write_rendering(sim.render_scene(sc, SMALL), tmp_path / "b")
    for key in a:
        assert a[key].read_bytes() == b[key].read_bytes(), key
    c = sim.render_scene(sim.Scene(5.0, -10.0, 40.0, seed=12, image_id="R"), SMALL)
    assert not np.array_equal(c.image, sim.render_scene(sc, SMALL).image)


def test_distorted_12_bit_with_fiducials(tmp_path):
    cfg = sim.SimConfig(width=96, height=96, fov_deg=40.0, k1=-0.1, bits=12, fiducials=True,
                        distractors=False)
    r = sim.render_scene(sim.Scene(0.0, 30.0, 50.0, seed=2), cfg)
    assert r.image.dtype == np.uint16 and r.image.max() == 4095       # marks at full scale
    p = sim.write_rendering(r, tmp_path)
    assert p["image"].suffix == ".tif"
    assert len(json.loads(p["sidecar"].read_text())["fiducials_px"]) == 8
    assert r.sidecar["camera"]["distortion"]["k1"] == -0.1


def test_config_and_suite_errors(tmp_path):
    with pytest.raises(InputError):
        sim.SimConfig.from_dict({"no_such_key": 1})
    for bad_value in ({"width": "abc"}, {"fiducials": 1}, {"truth_sources": "head2010"},
                      {"bits": 8.5}):
        with pytest.raises(InputError):
            sim.SimConfig.from_dict(bad_value)
    assert sim.SimConfig.from_dict({"width": 64.0, "fov_deg": 30}).width == 64
    with pytest.raises(InputError):
        sim.suite_scenes("no_such_suite", n=1, seed=0)
    bad = tmp_path / "s.yaml"
    bad.write_text("suites: {x: {scene: {gsd_m: [1, 2, 3]}}}\n")
    with pytest.raises(InputError):
        sim.suite_scenes("x", n=1, seed=0, path=bad)
    bad.write_text("[unclosed\n")
    with pytest.raises(InputError):
        sim.load_suites(bad)


def test_a_scene_or_camera_that_cannot_be_rendered_is_refused(rendered, tmp_path):
    base = {"lat_deg": 0.0, "lon_deg": 0.0, "alt_km": 100.0}
    for bad, message in (({"alt_km": float("nan")}, "alt_km must be a finite number"),
                         ({"roll_deg": float("nan")}, "roll_deg must be a finite number"),
                         ({"alt_km": 1e9}, r"altitude must be in \(0, 100000\] km"),
                         ({"alt_km": 0.0}, "altitude must be in"),
                         ({"lat_deg": 95.0}, "latitude and Sun elevation must be in")):
        with pytest.raises(InputError, match=message):
            sim.scene_pose(sim.Scene(**{**base, **bad}))
    for bad, message in (({"fov_deg": 0.0}, "field of view must be in"),
                         ({"fov_deg": 200.0}, "field of view must be in"),
                         ({"f_px": -5.0}, "f_px must be a positive")):
        with pytest.raises(InputError, match=message):
            sim.make_camera(sim.SimConfig(**bad))
    # a rendering whose sidecar is refused leaves no file behind (no image without sidecar)
    _, _, r = rendered
    bad = dataclasses.replace(r, sidecar={**r.sidecar, "prior": {**r.sidecar["prior"],
                                                                  "position_km": [1e9, 0, 0]}})
    with pytest.raises(InputError, match="beyond"):
        sim.write_rendering(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_an_image_too_large_or_too_small_is_refused_before_any_work():
    sim.check_render_size(4096, 4096)  # at the limit
    with pytest.raises(InputError, match="4097 x 4096 px image at supersample 1 casts 17 M"):
        sim.check_render_size(4097, 4096)
    sim.check_render_size(8, 8)
    scene = sim.Scene(lat_deg=0.0, lon_deg=0.0, alt_km=100.0)
    for cfg, message in ((sim.SimConfig(width=100_000), "casts 102 M rays, over .* 16.8 M"),
                         (sim.SimConfig(width=2048, height=2048, supersample=3), "38 M rays"),
                         (sim.SimConfig(width=5), "sides of 8 px or more"),
                         (sim.SimConfig(supersample=0), "supersample must be >= 1")):
        with pytest.raises(InputError, match=message):
            sim.render_scene(scene, cfg)


def test_suite_scenes_are_reproducible_and_prefix_stable():
    a, cfg = sim.suite_scenes("oblique", n=3, seed=4)
    b, _ = sim.suite_scenes("oblique", n=5, seed=4)
    assert a == b[:3]
    assert all(20.0 <= s.off_nadir_deg <= 40.0 for s in b)
    assert cfg.width == 1024


def test_cli_render_and_suite(tmp_path, capsys):
    from pipeline.cli.main import main

    rc = main(["simulate", "render", "--lat", "10", "--lon", "20", "--alt-km", "50",
               "--width", "64", "--height", "64", "--id", "CLI-1", "--set",
               "distractors=false", "--out", str(tmp_path / "one")])
    assert rc == 0 and (tmp_path / "one" / "CLI-1.png").exists()
    rc = main(["simulate", "suite", "tiny", "--n", "2", "--seed", "1", "--set", "width=48",
               "--set", "height=48", "--out", str(tmp_path / "s")])
    assert rc == 0
    index = json.loads((tmp_path / "s" / "index.json").read_text())
    assert [i["image_id"] for i in index["images"]] == ["tiny-1-0000", "tiny-1-0001"]
    rc = main(["simulate", "render", "--lat", "100", "--lon", "0", "--alt-km", "50",
               "--out", str(tmp_path / "x")])
    assert rc == 2
    # the index carries the simulator's fingerprint: the cache is current for n <= 2 only
    assert index["fingerprint"] == sim.simulator_fingerprint()
    assert sim.suite_is_current(tmp_path / "s" / "index.json", n=2)
    assert sim.suite_is_current(tmp_path / "s" / "index.json", n=1)
    assert not sim.suite_is_current(tmp_path / "s" / "index.json", n=3)
    assert not sim.suite_is_current(tmp_path / "nothing" / "index.json", n=1)


def test_fingerprint_tells_renders_of_another_simulator(tmp_path):
    """A render cache from an older simulator (or another suites file) is stale."""
    fp = sim.simulator_fingerprint()
    assert len(fp) == 16 and fp == sim.simulator_fingerprint()  # deterministic
    other = tmp_path / "suites.yaml"
    other.write_text(sim.DEFAULT_SUITES.read_text() + "\n# changed\n")
    assert sim.simulator_fingerprint(other) != fp
    index = tmp_path / "index.json"
    index.write_text(json.dumps({"n": 4, "fingerprint": "0" * 16}))
    assert not sim.suite_is_current(index, n=4)
    index.write_text(json.dumps({"n": 4}))  # written before fingerprints existed
    assert not sim.suite_is_current(index, n=4)
    index.write_text(json.dumps({"n": 4, "fingerprint": fp}))
    assert sim.suite_is_current(index, n=4)
    index.write_text("{not json")
    assert not sim.suite_is_current(index, n=4)


def test_real_texture_drape_reproduces_the_mosaic():
    """The WAC drape (project copy of the mosaic): a nadir view looks like the mosaic there."""
    cfg = sim.SimConfig(width=64, height=64, fov_deg=40.0, shading="mosaic", albedo="wac",
                        albedo_scale=1.0, albedo_offset=0.0, catalogue_craters=False,
                        distractors=False, roughness_rms_slope_deg=0.0, psf_sigma_px=0.0,
                        truth_sources=("head2010",), read_noise_e=0.0)
    sc = sim.Scene(lat_deg=9.62, lon_deg=-20.08, alt_km=300.0)   # Copernicus
    r = sim.render_scene(sc, cfg)
    H = W = 64
    uu, vv = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    from pipeline.geometry.camera import rays_world

    o, d = rays_world(r.camera, r.pose, np.stack([uu.ravel(), vv.ravel()], -1))
    X = o + r.range_km.reshape(-1, 1) * d
    lat = np.degrees(np.arcsin(X[:, 2] / np.linalg.norm(X, axis=1)))
    lon = np.degrees(np.arctan2(X[:, 1], X[:, 0]))
    expected = sim.sample_mosaic(sim.albedo_path("wac"), lat, lon)
    assert np.corrcoef(expected, r.image.ravel().astype(float))[0, 1] > 0.95
    names = {c["catalogue_id"] for c in r.craters if c["visible"]}
    assert any(c["diameter_km"] > 90 for c in r.craters if c["visible"]), names


def test_every_suite_of_the_suites_file_builds():
    doc = sim.load_suites()
    for name in doc["suites"]:
        scenes, cfg = sim.suite_scenes(name, n=2, seed=0, suites=doc)
        assert len(scenes) == 2 and cfg.width > 0
        for s in scenes:
            sim.scene_pose(s)                                  # a valid geometry


def test_truth_under_lens_distortion_and_gsd():
    cfg = sim.SimConfig(width=128, height=128, fov_deg=50.0, k1=-0.12, k2=0.02, p1=1e-3,
                        supersample=2)
    sc = sim.Scene(lat_deg=-22.0, lon_deg=15.5, alt_km=60.0, off_nadir_deg=20.0,
                   look_azimuth_deg=30.0, seed=8)
    r = sim.render_scene(sc, cfg)
    off = sim.rim_locus_offsets(r, min_diameter_px=8.0)
    assert off and np.median(np.hypot([o["du_px"] for o in off], [o["dv_px"] for o in off])) < 0.3
    nadir = sim.render_scene(sim.Scene(lat_deg=0.0, lon_deg=-30.0, alt_km=60.0, seed=1), SMALL)
    fx = sim.make_camera(SMALL).fx
    assert nadir.truth["gsd_km"]["centre"] == pytest.approx(60.0 / fx, rel=0.1)


def test_cross_source_duplicates_keep_the_priority_source():
    xyz = latlon_to_xyz(np.array([0.0, 0.05, 1.0, 1.02]), np.array([0.0, 0.0, 0.0, 0.0]))
    dia = np.array([10.0, 11.0, 20.0, 20.0])
    src = np.array(["salamuniccar", "head2010", "wang2022", "wang2022"], dtype=object)
    dup = sim.cross_source_duplicates(xyz, dia, src)
    # 0/1: one crater in two catalogues (1.5 km apart, D 10-11 km): head2010 wins;
    # 2/3: two craters of one catalogue overlapping: both drawn.
    assert dup.tolist() == [True, False, False, False]


def test_bicubic_dem_passes_through_the_cells_and_across_the_poles():
    from pipeline.geometry.dem import open_dem

    path = str(DEFAULT_DEM)
    dem = open_dem(path)
    lat_c, lon_c, z = dem.grid()
    rng = np.random.default_rng(0)
    i, j = rng.integers(0, len(lat_c), 200), rng.integers(0, len(lon_c), 200)
    np.testing.assert_allclose(sim.dem_heights(path, lat_c[i], lon_c[j]), z[i, j], atol=1e-6)
    # across the north pole: two points 1.5 km apart on either side agree
    a = sim.dem_heights(path, np.array([89.993]), np.array([30.0]))
    b = sim.dem_heights(path, np.array([89.993]), np.array([-150.0]))
    assert abs(a[0] - b[0]) < 0.05


def test_renders_at_the_apollo_0297_pose_resemble_the_real_frame(repo_root):
    """Real data (sample_images): the WAC drape and the synthetic surface rendered through the
    ISIS Apollo Metric camera at the SPICE pose correlate with the real frame; 10 km off, not."""
    import cv2

    from pipeline.geometry.apollo_metric import AlphaCube
    from pipeline.geometry.camera import Pose, camera_from_sidecar
    from pipeline.io.imageio import read_image

    side = json.loads((repo_root / "sample_images/AS15-M-0297.json").read_text())
    truth = json.loads((repo_root / "sample_images/AS15-M-0297.truth.json").read_text())
    n = 200
    cam = camera_from_sidecar(side["camera"]).for_rendering(AlphaCube.full_frame(n, n))
    R, C = np.array(truth["cam_from_world_rotation"]), np.array(truth["position_km"])
    frame, _ = read_image(repo_root / "sample_images/AS15-M-0297.png")
    frame = cv2.resize(frame, (n, n), interpolation=cv2.INTER_AREA)

    def ncc(a, b):
        a = a.astype(float) - cv2.GaussianBlur(a.astype(float), (0, 0), 5)
        b = b.astype(float) - cv2.GaussianBlur(b.astype(float), (0, 0), 5)
        a, b = a - a.mean(), b - b.mean()
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))

    east = np.cross([0.0, 0.0, 1.0], C)
    east /= np.linalg.norm(east)
    drape = sim.SimConfig(shading="mosaic", albedo="wac", albedo_scale=1.0, albedo_offset=0.0,
                          catalogue_craters=False, distractors=False,
                          roughness_rms_slope_deg=0.0, psf_sigma_px=0.0)
    model = sim.SimConfig(psf_sigma_px=0.5)
    for cfg, least in ((drape, 0.25), (model, 0.15)):
        score = [ncc(frame, sim.render_scene(sim.Scene(0, 0, 1, seed=1), cfg, camera=cam,
                                             pose=Pose.from_center(R, C + dx * east),
                                             sun=np.array(side["sun"]["direction"])).image)
                 for dx in (0.0, 10.0)]
        assert score[0] > least and score[0] > score[1] + 0.15, score
