"""pipeline.io.spice and ``selenofix sidecar`` on kernels written from a simulated orbit.

The kernels (SPK type 13, CK type 3, SCLK, FK, IK, LSK, a metakernel) are written with
spiceypy from closed-form truth (``spice_kernels.SimulatedOrbit``); what the sidecar holds
must be that truth: position to 1 m, attitude to 1e-6 rad.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import spiceypy as sp

from pipeline.core.errors import InputError
from pipeline.io.sidecar import load_sidecar
from pipeline.io.spice import spice_geometry
from tests.pipeline.io import spice_kernels as sk

ORBIT = sk.SimulatedOrbit()


@pytest.fixture(scope="module")
def kernels(tmp_path_factory):
    return sk.write_orbit_kernels(tmp_path_factory.mktemp("kernels"), ORBIT)


def _utc(et: float, kernels) -> str:
    sp.kclear()
    sp.furnsh(str(kernels["lsk"]))
    try:
        return sp.et2utc(et, "ISOC", 6) + "Z"
    finally:
        sp.kclear()


def _angle_rad(r1, r2) -> float:
    """The angle of the rotation between two rotation matrices (||R1 - R2||_F is
    2 sqrt(2) sin(angle / 2): exact to 1e-16 where arccos of the trace is not)."""
    d = np.linalg.norm(np.asarray(r1, float) - np.asarray(r2, float))
    return float(2.0 * np.arcsin(min(1.0, d / (2.0 * np.sqrt(2.0)))))


@pytest.mark.parametrize("dt", [0.0, 333.3, 605.0, 1199.9])
def test_geometry_reproduces_the_simulated_pose(kernels, dt):
    """On a sample of the kernels and between samples, up to their ends."""
    et = ORBIT.et0 + dt
    geo = spice_geometry([kernels["metakernel"]], instrument=sk.CAMERA,
                         time_utc=_utc(et, kernels))
    truth = ORBIT.truth(geo.et_tdb_s)
    assert abs(geo.et_tdb_s - et) < 1e-5
    assert np.linalg.norm(geo.position_km - truth["position_km"]) < 1e-3  # 1 m
    assert _angle_rad(geo.cam_from_world_rotation, truth["cam_from_world_rotation"]) < 1e-6
    # the apparent Sun (LT+S) lies within the aberration (1e-4 rad) of the geometric one
    assert np.degrees(np.arccos(geo.sun_direction @ truth["sun_direction"])) < 0.02
    for key in ("width", "height", "fx", "fy", "cx", "cy"):
        assert geo.camera[key] == pytest.approx(truth[key], abs=1e-9), key
    assert geo.instrument_id == sk.CAMERA_ID and geo.observer == sk.SC_NAME
    assert geo.ik["FOCAL_LENGTH"] == sk.FOCAL_MM
    assert sp.ktotal("ALL") == 0  # the pool is left empty


def test_geometric_sun_and_a_kernel_list(kernels):
    """The geometric Sun equals the truth; a list of kernels reads as the metakernel."""
    et = ORBIT.et0 + 100.0
    utc = _utc(et, kernels)
    names = ("lsk", "sclk", "fk", "ik", "spk", "ck", "moon_ck")
    listed = spice_geometry([kernels[k] for k in names], instrument=str(sk.CAMERA_ID),
                            time_utc=utc, sun_abcorr="NONE")
    meta = spice_geometry([kernels["metakernel"]], instrument=sk.CAMERA, time_utc=utc,
                          sun_abcorr="NONE")
    truth = ORBIT.truth(listed.et_tdb_s)
    assert np.linalg.norm(listed.sun_direction - truth["sun_direction"]) < 1e-9
    np.testing.assert_array_equal(listed.position_km, meta.position_km)
    np.testing.assert_array_equal(listed.cam_from_world_rotation, meta.cam_from_world_rotation)


def test_first_pixel_zero_moves_the_principal_point(kernels):
    utc = _utc(ORBIT.et0 + 50.0, kernels)
    one = spice_geometry([kernels["metakernel"]], instrument=sk.CAMERA, time_utc=utc)
    zero = spice_geometry([kernels["metakernel"]], instrument=sk.CAMERA, time_utc=utc,
                          first_pixel=0.0)
    assert zero.camera["cx"] == one.camera["cx"] + 1.0
    assert zero.camera["cy"] == one.camera["cy"] + 1.0


@pytest.mark.parametrize("case, message", [
    ("missing file", "no such kernel file"),
    ("unknown instrument", "unknown instrument 'NO_SUCH_CAMERA'"),
    ("after coverage", "SPKINSUFFDATA"),
    ("no lsk", "no leapseconds kernel"),
    ("no moon ck", "MOON_ME"),
    ("not binary", "is not a SPICE binary kernel"),
    ("metakernel names a missing file", "could not be located"),
    ("no ik", "no field of view"),
])
def test_bad_kernels_are_one_input_error(kernels, tmp_path, case, message):
    names = ["lsk", "sclk", "fk", "ik", "spk", "ck", "moon_ck"]
    instrument, dt = sk.CAMERA, 10.0
    paths = [kernels[k] for k in names]
    if case == "missing file":
        paths.append(tmp_path / "gone.bsp")
    elif case == "unknown instrument":
        instrument = "NO_SUCH_CAMERA"
    elif case == "after coverage":
        dt = ORBIT.duration_s + 3600.0
    elif case == "no lsk":
        paths.remove(kernels["lsk"])
    elif case == "no moon ck":
        paths.remove(kernels["moon_ck"])
    elif case == "not binary":
        (tmp_path / "text.bc").write_text("not a kernel\n")
        paths.append(tmp_path / "text.bc")
    elif case == "metakernel names a missing file":
        meta = tmp_path / "bad.tm"
        meta.write_text(kernels["metakernel"].read_text().replace("simsat.bc", "gone.bc"))
        paths = [meta]
    elif case == "no ik":
        paths.remove(kernels["ik"])
    with pytest.raises(InputError, match=message) as exc:
        spice_geometry(paths, instrument=instrument, time_utc=_utc(ORBIT.et0 + dt, kernels))
    assert "\n" not in str(exc.value)
    assert sp.ktotal("ALL") == 0


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pipeline.cli.main", "sidecar",
                           *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def test_cli_writes_a_sidecar_the_pipeline_reads(kernels, tmp_path):
    et = ORBIT.et0 + 421.0
    out = tmp_path / "SIM-0001.json"
    proc = _cli(kernels["metakernel"], "--instrument", sk.CAMERA, "--time", _utc(et, kernels),
                "--image-id", "SIM-0001", "--out", out, "--position-sigma-km", "0.5")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(out)
    side = load_sidecar(out)
    truth = ORBIT.truth(et)
    assert np.linalg.norm(side.prior.position_km - truth["position_km"]) < 1e-3
    assert _angle_rad(side.prior.cam_from_world_rotation, truth["cam_from_world_rotation"]) \
        < 1e-6
    assert side.prior.position_sigma_km == 0.5 and side.prior.attitude_sigma_deg == 0.6
    assert side.camera["fx"] == 10000.0 and side.camera["width"] == sk.SAMPLES
    spice = json.loads(out.read_text())["source"]["spice"]
    assert spice["instrument"] == sk.CAMERA and "simsat.bc" in spice["kernels"]


def test_cli_checks_the_image_size(kernels, tmp_path):
    from pipeline.io.imageio import write_tiff

    image = tmp_path / "small.tif"
    write_tiff(image, np.zeros((100, 120), np.float32))
    proc = _cli(kernels["metakernel"], "--instrument", sk.CAMERA, "--time",
                _utc(ORBIT.et0 + 5, kernels), "--image", image)
    assert proc.returncode == 2
    assert "small.tif: is 120 x 100 px, the IK's CCD 1024 x 768 px" in proc.stderr
    assert not image.with_suffix(".json").exists()
    image = tmp_path / "full.tif"
    write_tiff(image, np.zeros((sk.LINES, sk.SAMPLES), np.float32))
    proc = _cli(kernels["metakernel"], "--instrument", sk.CAMERA, "--time",
                _utc(ORBIT.et0 + 5, kernels), "--image", image)
    assert proc.returncode == 0, proc.stderr
    assert load_sidecar(image.with_suffix(".json")).image_id == "full"


@pytest.mark.parametrize("args, message", [
    (["--instrument", "NOPE"], "unknown instrument 'NOPE'"),
    (["--time", "2030-01-01T00:00:00Z"], "position of SIMSAT at 2030-01-01T00:00:00.000Z"),
    (["--time", "yesterday"], "time 'yesterday'"),
    (["--position-sigma-km", "0"], "--position-sigma-km must be a positive number"),
])
def test_cli_errors_are_one_line_exit_2_no_output(kernels, tmp_path, args, message):
    base = {"--instrument": sk.CAMERA, "--time": _utc(ORBIT.et0 + 5, kernels),
            "--position-sigma-km": "1"}
    base.update(dict(zip(args[::2], args[1::2], strict=True)))
    out = tmp_path / "x.json"
    proc = _cli(kernels["metakernel"], *[v for kv in base.items() for v in kv],
                "--image-id", "X", "--out", out)
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


def _with_ik(kernels, tmp_path, edit) -> list:
    """The kernels with the IK rewritten by ``edit(text) -> text``."""
    ik = tmp_path / "edited.ti"
    ik.write_text(edit(kernels["ik"].read_text()))
    return [ik if k == "ik" else kernels[k]
            for k in ("lsk", "sclk", "fk", "ik", "spk", "ck", "moon_ck")]


def test_ccd_center_stands_in_for_the_boresight_pixel(kernels, tmp_path):
    i = sk.CAMERA_ID

    def edit(text):
        text = text.replace(f"INS{i}_BORESIGHT_SAMPLE", f"INS{i}_XB_SAMPLE")
        text = text.replace(f"INS{i}_BORESIGHT_LINE", f"INS{i}_XB_LINE")
        return text.replace("\\begintext", f"INS{i}_CCD_CENTER = ( 300.5 200.5 )\n\\begintext")

    geo = spice_geometry(_with_ik(kernels, tmp_path, edit), instrument=sk.CAMERA,
                         time_utc=_utc(ORBIT.et0 + 20, kernels))
    assert (geo.camera["cx"], geo.camera["cy"]) == (300.0, 200.0)


def test_an_ik_without_the_pixel_pitch_names_the_keyword(kernels, tmp_path):
    i = sk.CAMERA_ID
    paths = _with_ik(kernels, tmp_path, lambda t: t.replace(f"INS{i}_PIXEL_PITCH", "X_PITCH"))
    with pytest.raises(InputError, match=f"its IK lacks INS{i}_PIXEL_PITCH$"):
        spice_geometry(paths, instrument=sk.CAMERA, time_utc=_utc(ORBIT.et0 + 20, kernels))
