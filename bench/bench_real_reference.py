"""An independent reference pose for the real Apollo 15 frames: registration to the WAC mosaic.

For AS15-M-0295..0298: the LROC WAC mosaic draped on LOLA is rendered through the frame's
camera model at the ISIS SPICE pose (0295/0296: 0297's, extrapolated along the orbit,
``sample_images/README.md``), the frame is registered to it (ECC homography,
band-passed), the ties give a pose (``pipeline.evaluate.mosaic_registration``); then the drape is
rendered again at that pose and registered once more (the second pass shows the first was
converged). The spread over four pass bands and two copies of the mosaic is the reference's
own repeatability. The crater fix of the whole pipeline (default configuration, the sample
sidecars' priors) is compared with both references.

    python bench/bench_real_reference.py --out bench/results/real_reference.json [--quick]

``--quick``: one band, the project's half-resolution mosaic copy only.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.core.config import DEFAULT_DEM  # noqa: E402
from pipeline.evaluate.mosaic_registration import pose_from_mosaic, render_mosaic_drape  # noqa: E402
from pipeline.geometry.apollo_metric import AlphaCube  # noqa: E402
from pipeline.geometry.camera import Pose, camera_from_sidecar  # noqa: E402
from pipeline.geometry.dem import open_dem  # noqa: E402
from pipeline.io.imageio import read_image  # noqa: E402
from pipeline.simulate import simulate as sim  # noqa: E402

IMAGES = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")
BANDS = ((1.0, 8.0), (2.0, 10.0), (3.0, 20.0), (1.0, 30.0))
N_PX = 506          # rendering grid: half the sample frames' 1012 px (WAC pixel = 6 px here)
MARGIN_PX = 25      # border left out of the registration (film edge, fiducial band)


def angle_deg(Ra, Rb) -> float:
    """Angle of the rotation between two camera-from-world rotations, deg."""
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(Ra @ Rb.T).as_rotvec())))


# crater fixes compared: the default configuration, the same with the 2 GSD sigma cap lifted
# (what the estimate is when refused), and with the systematic nuisances (common image shift
# and height) at the magnitudes measured against SPICE (resect.md, the nuisances' table)
FIX_VARIANTS = {"default": [],
                "uncapped": ["--set", "resect.max_position_sigma_gsd=1000"],
                "nuisance_8px_1km": ["--set", "resect.bias_sigma_px=8", "--set",
                                     "resect.height_sigma_km=1", "--set",
                                     "resect.max_position_sigma_gsd=1000"]}


def sample_pose(iid: str, kind: str) -> Pose:
    """A sample frame's reference pose: ``kind`` ``truth`` (SPICE) or ``wac_reference``."""
    t = json.loads((REPO / "sample_images" / f"{iid}.{kind}.json").read_text())
    return Pose.from_center(np.array(t["cam_from_world_rotation"]), np.array(t["position_km"]))


def crater_fix(iid: str, out: Path, extra: list[str]) -> dict:
    """The pipeline's fix of a sample frame (its sidecar's prior)."""
    from pipeline.cli.main import main as cli_main

    code = cli_main(["run", str(REPO / "sample_images" / f"{iid}.png"), "--out", str(out),
                     "--to", "resect", "--no-report", "--quiet", *extra])
    fix = json.loads((out / iid / "04_resect" / "latest" / "fix.json").read_text())
    fix["exit"] = code
    return fix


def compare(R, C, R_ref, C_ref) -> dict:
    d = np.asarray(C) - np.asarray(C_ref)
    return {"position_km": float(np.linalg.norm(d)), "delta_km": np.round(d, 4).tolist(),
            "attitude_deg": angle_deg(np.asarray(R), np.asarray(R_ref))}


def run_image(iid: str, *, bands, mosaics, dem, tmp: Path) -> dict:
    side = json.loads((REPO / "sample_images" / f"{iid}.json").read_text())
    truth = json.loads((REPO / "sample_images" / f"{iid}.truth.json").read_text())
    cam = camera_from_sidecar(side["camera"]).for_rendering(AlphaCube.full_frame(N_PX, N_PX))
    sun = np.array(side["sun"]["direction"])
    R_s, C_s = np.array(truth["cam_from_world_rotation"]), np.array(truth["position_km"])
    spice = Pose.from_center(R_s, C_s)
    frame, _ = read_image(REPO / "sample_images" / f"{iid}.png")
    frame = cv2.resize(np.asarray(frame, np.float32), (N_PX, N_PX), interpolation=cv2.INTER_AREA)
    mask = np.zeros(frame.shape, bool)
    mask[MARGIN_PX:-MARGIN_PX, MARGIN_PX:-MARGIN_PX] = True

    runs = []
    for mosaic in mosaics:
        ren0 = render_mosaic_drape(cam, spice, sun, mosaic=mosaic)
        for band in bands:
            t0 = time.perf_counter()
            first = pose_from_mosaic(frame, cam, spice, ren0, dem, band_px=band, mask=mask)
            ren1 = render_mosaic_drape(cam, first.pose, sun, mosaic=mosaic)
            second = pose_from_mosaic(frame, cam, first.pose, ren1, dem, band_px=band, mask=mask)
            runs.append({
                "mosaic": mosaic, "band_px": list(band),
                "first": {"ecc": first.ecc, "shift_px_centre_506": first.shift_px_centre,
                          "tie_rms_px": first.tie_rms_px,
                          **compare(first.pose.R, first.pose.center_km, R_s, C_s)},
                "second": {"ecc": second.ecc, "shift_px_centre_506": second.shift_px_centre,
                           "tie_rms_px": second.tie_rms_px, "n_ties": second.n_ties,
                           "vs_first": compare(second.pose.R, second.pose.center_km,
                                               first.pose.R, first.pose.center_km),
                           **compare(second.pose.R, second.pose.center_km, R_s, C_s)},
                "R": second.pose.R.tolist(), "C_km": second.pose.center_km.tolist(),
                "time_s": time.perf_counter() - t0})
    # the reference: the mean over the bands of the finest mosaic (rotation mean on SO(3));
    # spread = repeatability. The half-resolution copy (4.3 km px) is reported beside it.
    best = [r for r in runs if r["mosaic"] == mosaics[-1]]
    Cs = np.array([r["C_km"] for r in best])
    rots = Rotation.from_matrix(np.array([r["R"] for r in best]))
    R_ref, C_ref = rots.mean().as_matrix(), Cs.mean(axis=0)
    spread_km = float(np.sqrt(((Cs - C_ref) ** 2).sum(1).mean())) if len(best) > 1 else None
    spread_deg = (float(np.sqrt(np.mean([angle_deg(np.array(r["R"]), R_ref) ** 2
                                          for r in best]))) if len(best) > 1 else None)
    per_mosaic = {}
    for m in mosaics:
        sel = [r for r in runs if r["mosaic"] == m]
        Rm = Rotation.from_matrix(np.array([r["R"] for r in sel])).mean().as_matrix()
        Cm = np.mean([r["C_km"] for r in sel], axis=0)
        per_mosaic[m] = {"vs_spice": compare(Rm, Cm, R_s, C_s),
                         "vs_reference": compare(Rm, Cm, R_ref, C_ref)}

    row = {"image_id": iid, "runs": runs,
           "reference": {"mosaic": mosaics[-1], "R": R_ref.tolist(), "C_km": C_ref.tolist(),
                         "rms_spread_km": spread_km, "rms_spread_deg": spread_deg,
                         "vs_spice": compare(R_ref, C_ref, R_s, C_s)},
           "per_mosaic": per_mosaic, "fixes": {}}
    for variant, extra in FIX_VARIANTS.items():
        fix = crater_fix(iid, tmp / f"out-{variant}", extra)
        f = {"status": fix.get("status"), "reason": fix.get("reason", ""),
             "n_inliers": fix.get("n_inliers"), "position_sigma_km": fix.get("position_sigma_km"),
             "gsd_nadir_km": fix.get("gsd_nadir_km"), "set": extra}
        if fix.get("position_km") is not None:
            R_f, C_f = np.array(fix["cam_from_world_rotation"]), np.array(fix["position_km"])
            cov = np.array(fix["position_cov_km2"])
            for name, (Rr, Cr) in {"vs_spice": (R_s, C_s), "vs_reference": (R_ref, C_ref)}.items():
                c = compare(R_f, C_f, Rr, Cr)
                d = C_f - Cr
                c["mahalanobis"] = float(np.sqrt(d @ np.linalg.solve(cov, d)))
                c["gsd"] = c["position_km"] / fix["gsd_nadir_km"]
                f[name] = c
        row["fixes"][variant] = f
    return row


def write_reference(row: dict, mosaic: str, bands) -> Path:
    """The reference pose as a ``selenofix.truth/1`` file beside the sample frame."""
    from pipeline.io.atomic import atomic_write

    iid, ref = row["image_id"], row["reference"]
    truth = json.loads((REPO / "sample_images" / f"{iid}.truth.json").read_text())
    doc = {"schema": truth["schema"], "image_id": iid, "frame": "MOON_ME",
           "position_km": ref["C_km"], "cam_from_world_rotation": ref["R"],
           "source": {"pose_source": "LROC WAC mosaic draped on LOLA LDEM_4, ECC registration "
                                     "(pipeline/evaluate/mosaic_registration.py, "
                                     "bench/bench_real_reference.py --write-reference)",
                      "mosaic": Path(sim.ALBEDO_FILES[mosaic]).name,
                      "bands_px": [list(b) for b in bands], "grid_px": N_PX,
                      "repeatability_km": ref["rms_spread_km"],
                      "repeatability_deg": ref["rms_spread_deg"],
                      "vs_spice": ref["vs_spice"], "image": f"{iid}.png"}}
    path = REPO / "sample_images" / f"{iid}.wac_reference.json"
    with atomic_write(path) as fh:
        fh.write(json.dumps(doc, indent=1) + "\n")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "bench/results/real_reference.json")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--write-reference", action="store_true",
                    help="write sample_images/<id>.wac_reference.json (the reference poses)")
    a = ap.parse_args(argv)
    bands = BANDS[1:2] if a.quick else BANDS
    mosaics = ["wac"] + ([] if a.quick or not sim.ALBEDO_FILES["wac_full"].exists()
                         else ["wac_full"])
    dem = open_dem(DEFAULT_DEM)
    tmp = Path(tempfile.mkdtemp(prefix="bench_ref_"))
    t0 = time.perf_counter()
    try:
        rows = [run_image(i, bands=bands, mosaics=mosaics, dem=dem, tmp=tmp) for i in IMAGES]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    res = {"quick": a.quick, "n_px": N_PX, "bands_px": [list(b) for b in bands],
           "mosaics": mosaics, "images": rows, "wall_s": time.perf_counter() - t0}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=1))
    if a.write_reference:
        for r in rows:
            write_reference(r, mosaics[-1], bands)
    for r in rows:
        ref = r["reference"]
        print(f"{r['image_id']}: WAC reference vs SPICE {ref['vs_spice']['position_km']:.3f} km "
              f"{ref['vs_spice']['attitude_deg']:.3f} deg (spread {ref['rms_spread_km']} km, "
              f"{ref['rms_spread_deg']} deg)")
        for variant, f in r["fixes"].items():
            print(f"  fix {variant}: {f['status']}", end="")
            if "vs_reference" in f:
                print(f": vs SPICE {f['vs_spice']['position_km']:.3f} km "
                      f"{f['vs_spice']['attitude_deg']:.3f} deg "
                      f"(m {f['vs_spice']['mahalanobis']:.1f}), vs WAC reference "
                      f"{f['vs_reference']['position_km']:.3f} km "
                      f"{f['vs_reference']['attitude_deg']:.3f} deg "
                      f"(m {f['vs_reference']['mahalanobis']:.1f})")
            else:
                print(f" ({f['reason'][:80]})")
    print(f"wall {res['wall_s']:.0f} s -> {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
