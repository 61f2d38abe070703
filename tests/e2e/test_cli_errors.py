"""Bad input through the real command line: exit 2, one line naming the file, nothing written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.io.imageio import write_png

SIDECAR = {
    "schema": "selenofix.image/1", "image_id": "E2E-1", "time_utc": "2020-01-01T00:00:00Z",
    "camera": {"model": "pinhole", "width": 32, "height": 32, "fx": 50.0, "fy": 50.0,
               "cx": 16.0, "cy": 16.0},
    "prior": {"frame": "MOON_ME", "position_km": [1850.0, 0.0, 0.0], "position_sigma_km": 5.0,
              "cam_from_world_rotation": [[0, 1, 0], [0, 0, -1], [-1, 0, 0]],
              "attitude_sigma_deg": 1.0},
    "sun": {"frame": "MOON_ME", "direction": [1, 0, 0]},
}


def selenofix(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pipeline.cli.main", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=120)


def good_image(folder: Path, name="E2E-1") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    img = folder / f"{name}.png"
    write_png(img, (np.random.default_rng(0).random((32, 32)) * 255).astype(np.uint8))
    img.with_suffix(".json").write_text(json.dumps(SIDECAR))
    return img


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[:100])


def _sidecar(p: Path, text: str) -> None:
    p.with_suffix(".json").write_text(text)


def _drop(key):
    doc = json.loads(json.dumps(SIDECAR))
    section, _, leaf = key.partition(".")
    if leaf:
        del doc[section][leaf]
    else:
        del doc[section]
    return json.dumps(doc)


CASES = {
    "missing image": (lambda p: p.unlink(), "image not found"),
    "unreadable image": (lambda p: p.write_bytes(b"GIF89a nonsense"), "unreadable image"),
    "truncated image": (_truncate, "truncated PNG"),
    "missing sidecar": (lambda p: p.with_suffix(".json").unlink(), "sidecar not found"),
    "sidecar missing key": (lambda p: _sidecar(p, _drop("prior.position_km")),
                            "missing key 'prior.position_km'"),
    "sidecar wrong type": (lambda p: _sidecar(p, json.dumps(SIDECAR).replace(
        '"fx": 50.0', '"fx": "fifty"')), "key 'camera.fx' must be a number"),
    "sidecar camera inside the Moon": (lambda p: _sidecar(p, json.dumps(SIDECAR).replace(
        '"position_km": [1850.0, 0.0, 0.0]', '"position_km": [1.85, 0.0, 0.0]')),
        "key 'prior.position_km' is 1.85 km from the Moon's centre, under its lowest ground"),
    "sidecar position in metres": (lambda p: _sidecar(p, json.dumps(SIDECAR).replace(
        '"position_km": [1850.0, 0.0, 0.0]', '"position_km": [1850000.0, 0.0, 0.0]')),
        "key 'prior.position_km' is 1.85e+06 km from the Moon's centre, beyond 1e+06 km"),
    "sidecar NaN": (lambda p: _sidecar(p, json.dumps(SIDECAR).replace(
        '"position_sigma_km": 5.0', '"position_sigma_km": NaN')), "not a valid JSON sidecar"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_exits_2_with_one_line(tmp_path, case):
    img = good_image(tmp_path / "in")
    spoil, message = CASES[case]
    spoil(img)
    out = tmp_path / "runs"
    proc = selenofix("run", img, "--out", out)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("note:")]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("selenofix: error: ") and message in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("args, message", [
    (["--set", "detect.no_such_key=1"], "unknown"),
    (["--set", "dem.lon_limit_deg=east"], "key 'dem.lon_limit_deg' must be float"),
    (["--set", "nonsense"], "expected section.key=value"),
    (["--config", "missing.yaml"], "missing.yaml: config file not found"),
    (["--to", "nowhere"], "invalid choice"),
    (["--set", "resect.method=opencv"], "key 'resect.method' must be 'pycolmap' | "),
    (["--set", "identify.mode=lsot"], "key 'identify.mode' must be 'auto' | 'tracking' | "),
    (["--set", "identify.index_path=nowhere.npz"], "nowhere.npz: identify.index_path: triad"),
    (["--set", "correct.fiducial_layout=nowhere.json"], "unreadable fiducial layout"),
    (["--set", f"dem.path={Path(__file__).resolve()}"], "not a readable raster"),
    (["--set", f"catalogue.path={Path(__file__).resolve()}"], "not a readable Parquet"),
    (["--set", "heights.p_step=1e-9"], "makes 5500000001 powers, over 10000"),
])
def test_bad_options_exit_2(tmp_path, args, message):
    img = good_image(tmp_path / "in")
    proc = selenofix("run", img, "--out", tmp_path / "runs", *args)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("args, line", [
    (["run"], "selenofix: error: run: the following arguments are required: IMAGE"),
    (["catalogue", "transform", "--out"],
     "selenofix: error: catalogue transform: argument --out: expected one argument"),
    (["--nonsense"], "selenofix: error: unrecognized arguments: --nonsense"),
])
def test_a_usage_error_is_one_line_naming_the_command_once(args, line):
    proc = selenofix(*args)
    assert proc.returncode == 2
    assert proc.stderr.strip() == line


@pytest.mark.parametrize("args, message", [
    (["--radius", "inf"], "51012 catalogue objects within inf R (sphere) of 0.0, 0.0, over 4000"),
    (["--min-ref", "0"], "--min-ref must be >= 1"),
    (["--lat-limit", "nan"], "--lat-limit in (0, 90]"),
])
def test_heights_options_out_of_range_exit_2(tmp_path, args, message):
    proc = selenofix("heights", "--lat", "0", "--lon", "0", "--out", tmp_path / "sel.csv", *args)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "sel.csv").exists()


@pytest.mark.parametrize("grid, message", [
    ("0:1e9:1", "makes 1000000001 powers, over 10000"),
    ("0:inf:1", "need 0 <= start <= stop (finite)"),
    ("1:2", "must be START:STOP:STEP"),
])
def test_heights_power_grid_is_checked_before_the_data_are_read(grid, message):
    proc = selenofix("heights", "--lat", "0", "--lon", "0", "--p-grid", grid,
                     "--catalogue", "no_such_catalogue.parquet")
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args, message", [
    (["--d-min-km", "10", "--d-max-km", "5"], "the diameters need 0 <= d_min_km <= d_max_km"),
    (["--max-neighbours", "0"], "max_neighbours must be >= 2"),
    (["--d-min-km", "5000", "--d-max-km", "6000"], "0 craters of 5000-6000 km: a triad needs 3"),
])
def test_a_triad_index_that_cannot_be_built_is_refused(tmp_path, args, message):
    proc = selenofix("catalogue", "build-index", "--out", tmp_path / "i.npz", *args)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_status_of_a_non_result_folder(tmp_path):
    proc = selenofix("status", tmp_path)
    assert proc.returncode == 2 and "not a selenofix image result folder" in proc.stderr


# Each command that writes a file (or into a folder) given on the command line, with a folder
# (or a file) in the way: refused as the arguments are read, before any work.
OUTPUT_ARGS = {
    "run --out": (["run", "IMG", "--out", "FILE"], "is a file; give a folder"),
    "run --out under a file": (["run", "IMG", "--out", "FILE/runs"], "is a file, not a folder"),
    "batch --out": (["batch", "IMG", "--out", "FILE"], "is a file; give a folder"),
    "simulate suite --out": (["simulate", "suite", "trn", "--out", "FILE"],
                             "is a file; give a folder"),
    "export-isis --cnet": (["export-isis", "DIR", "--cnet", "DIR"], "is a folder; give the file"),
    "heights --out": (["heights", "--lat", "0", "--lon", "0", "--out", "DIR"], "is a folder"),
    "import-isis --out": (["import-isis", "DIR/x.cub", "--out", "DIR"], "is a folder"),
    "catalogue build-index --out": (["catalogue", "build-index", "--out", "FILE/i.npz"],
                                    "is a file, not a folder"),
    "catalogue transform --out": (["catalogue", "transform", "--out", "DIR"], "is a folder"),
    "catalogue build --out": (["catalogue", "build", "--sources", "DIR", "--dem", "DIR",
                               "--out", "DIR"], "is a folder"),
}


@pytest.mark.parametrize("case", sorted(OUTPUT_ARGS))
def test_an_output_path_in_the_way_exits_2_before_any_work(tmp_path, case):
    img = good_image(tmp_path / "in")
    folder = tmp_path / "a_folder"
    folder.mkdir()
    a_file = tmp_path / "a_file"
    a_file.write_text("keep")
    args, message = OUTPUT_ARGS[case]
    sub = {"IMG": str(img), "FILE": str(a_file), "DIR": str(folder)}
    args = [a.replace("FILE", sub["FILE"]).replace("DIR", sub["DIR"]) if a != "IMG" else sub[a]
            for a in args]
    proc = selenofix(*args)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("note:")]
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert a_file.read_text() == "keep" and list(folder.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "a_folder", "in"]


@pytest.mark.parametrize("command, spoilt, text, message", [
    ("report", "fix.json", "{broken", "fix.json: cannot read (JSONDecodeError)"),
    ("report", "run.json", "", "run.json: cannot read (JSONDecodeError)"),
    ("status", "config.yaml", "a: [", "config.yaml: not valid YAML"),
])
def test_a_damaged_result_folder_exits_2_naming_the_file(tmp_path, command, spoilt, text,
                                                         message):
    folder = tmp_path / "E2E-1"
    folder.mkdir()
    (folder / "run.json").write_text(json.dumps({"image_id": "E2E-1", "image": "x.png",
                                                 "meta": "x.json", "stages": {}}))
    (folder / "config.yaml").write_text("{}\n")
    (folder / spoilt).write_text(text)
    before = sorted(p.name for p in folder.iterdir())
    proc = selenofix(command, folder)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert sorted(p.name for p in folder.iterdir()) == before


def test_a_dem_that_is_not_lunar_is_refused_before_any_output(tmp_path):
    import rasterio
    from rasterio.transform import Affine

    dem = tmp_path / "earth.tif"
    with rasterio.open(dem, "w", driver="GTiff", height=8, width=8, count=1, dtype="float32",
                       crs="EPSG:4326", transform=Affine(1, 0, 0, 0, -1, 8)) as ds:
        ds.write(np.zeros((1, 8, 8), np.float32))
    img = good_image(tmp_path / "in")
    proc = selenofix("run", img, "--out", tmp_path / "runs", "--set", f"dem.path={dem}")
    assert proc.returncode == 2 and "CRS is not lunar" in proc.stderr, proc.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("args, message", [
    (["--jobs", "0"], "argument --jobs: expected a whole number >= 1, got '0'"),
    (["--dask", "nonsense"], "argument --dask: expected local:N or a scheduler address"),
    (["--dask", "local:0"], "argument --dask: expected local:N with N >= 1, got 'local:0'"),
])
def test_bad_batch_options_exit_2_before_any_work(tmp_path, args, message):
    img = good_image(tmp_path / "in")
    proc = selenofix("batch", img, "--out", tmp_path / "runs", *args)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert not (tmp_path / "runs").exists()
