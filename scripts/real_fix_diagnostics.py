"""Why the two Apollo 15 fixes land where they do: leave-one-out and the frame-to-frame baseline.

Runs the whole pipeline on AS15-M-0295..0298 from their sidecar priors, with the
``position_sigma`` cap lifted (so that the frames the cap refuses show their estimates), then:

* **leave-one-out**: stage ``resect`` again with each identified match removed in turn; the
  spread of the fix against the WAC-registered reference shows whether one crater (a wrong
  identification, a bad catalogue position) drives the error;
* **errors in the orbit's axes**: each fix minus the reference, along-track (the SPICE
  baseline from 0297 to 0298, made horizontal), cross-track and radial, with the fix's own
  sigmas on those axes;
* **the baselines**: the position of each frame minus that of the one before, from the fixes,
  from the WAC reference and from SPICE (for 0295/0296: its two-body extrapolation). The
  orbit between two frames 25 s apart is known far better than either position, so a
  baseline that differs from SPICE's shows an error that the two fixes do not share;
* **the joint fit** (:func:`pipeline.evaluate.strip.fit_strip`) of the four frames from each frame's
  inliers and error model (stage ``resect``'s): each frame alone, all four with one offset
  per shared crater, and the same with the SPICE baselines as constraints.

Writes ``bench/results/real_fix_diagnostics.json`` (about 20 s). See docs/real-frames.md.

    python scripts/real_fix_diagnostics.py [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_fix import _latest, resect_direct  # noqa: E402

from pipeline.cli.main import main as cli_main  # noqa: E402
from pipeline.resect.resection import rotation_angle_deg  # noqa: E402

BASELINE_SIGMA_KM = 0.05  # of each component of a SPICE baseline between frames 25 s apart

#: consecutive frames, 25.2 s apart; 0295/0296's SPICE pose is 0297's extrapolated along the orbit
FRAMES = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")
UNCAPPED = {"max_position_sigma_gsd": 1000.0}


def _pose(path: Path) -> tuple[np.ndarray, np.ndarray]:
    d = json.loads(path.read_text())
    return np.array(d["cam_from_world_rotation"]), np.array(d["position_km"])


def orbit_axes(c_first, c_second) -> np.ndarray:
    """Rows: along-track (the baseline, made horizontal), cross-track, radial (unit vectors).

    Parameters
    ----------
    c_first, c_second : array_like, shape (3,)
        Positions of two frames of one orbit, km.

    Returns
    -------
    ndarray, shape (3, 3)
    """
    c0, c1 = np.asarray(c_first, float), np.asarray(c_second, float)
    if c0.shape != (3,) or c1.shape != (3,):
        raise ValueError("positions must have shape (3,)")
    up = c0 / np.linalg.norm(c0)
    cross = np.cross(up, c1 - c0)
    cross /= np.linalg.norm(cross)
    return np.array([np.cross(cross, up), cross, up])


def strip_frame(run: Path, meta: Path, cat, where: dict, cfg):
    """The :class:`pipeline.evaluate.strip.StripFrame` of one run (its resect inliers, their
    noise and rim-centre offsets as the stage used them) and the catalogue rows of its craters
    (``where``: catalogue id -> row)."""
    import csv

    from pipeline.evaluate.strip import StripFrame
    from pipeline.geometry.camera import Pose, camera_from_sidecar, project_world
    from pipeline.io.sidecar import load_sidecar
    from pipeline.io.stagefiles import read_craters
    from pipeline.resect.noise import NoiseModel, detection_sigmas, rim_plane_points

    camera = camera_from_sidecar(load_sidecar(meta).camera, path=meta)
    fix = json.loads((_latest(run / "04_resect") / "fix.json").read_text())
    with open(_latest(run / "04_resect") / "residuals.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    _, d_px = read_craters(_latest(run / "02_detect") / "craters.csv")
    rows_cat = np.array([where[r["catalogue_id"]] for r in rows])
    noise = NoiseModel.from_config(cfg)
    X = rim_plane_points(cat.xyz_km[rows_cat],
                         np.asarray(cat.column("diameter_km"), float)[rows_cat], model=noise)
    R = np.array(fix["cam_from_world_rotation"])
    C = np.array(fix["position_km"])
    uv = np.array([[float(r["u_px"]), float(r["v_px"])] for r in rows])
    proj = np.array([[float(r["u_proj_px"]), float(r["v_proj_px"])] for r in rows])
    offset = proj - project_world(camera, Pose.from_center(R, C), X)[0]
    sig = detection_sigmas(d_px[[int(r["detection"]) for r in rows]], uv_px=uv,
                           width=camera.width, height=camera.height, model=noise)
    return StripFrame(camera, R, C, uv, np.zeros(len(rows), int), sig, offset), rows_cat


def joint_fits(runs: dict, metas: dict, spice: dict, ref: dict) -> dict:
    """Each frame alone, the four jointly, and jointly with the SPICE baselines."""
    from dataclasses import replace

    from pipeline.catalogue.catalogue import load_catalogue
    from pipeline.evaluate.strip import fit_strip
    from pipeline.resect.noise import NoiseModel, catalogue_sigmas, rim_plane_points
    from pipeline.run.registry import load_settings

    cfg = load_settings().section("resect")
    cat = load_catalogue()
    where = {c: k for k, c in enumerate(cat.column("id"))}
    frames, cat_rows = [], []
    for iid in FRAMES:
        f, rows = strip_frame(runs[iid], metas[iid], cat, where, cfg)
        frames.append(f)
        cat_rows.append(rows)
    table = np.unique(np.concatenate(cat_rows))
    pos = {r: k for k, r in enumerate(table)}
    frames = [replace(f, crater=np.array([pos[r] for r in rows]))
              for f, rows in zip(frames, cat_rows, strict=True)]
    D = np.asarray(cat.column("diameter_km"), float)[table]
    noise = NoiseModel.from_config(cfg)
    X = rim_plane_points(cat.xyz_km[table], D, model=noise)
    s_xy, s_h = catalogue_sigmas(D, model=noise)
    base = np.diff(np.array([spice[i][1] for i in FRAMES]), axis=0)
    fits = {"alone": [fit_strip([f], X, s_xy, s_h) for f in frames],
            "joint": fit_strip(frames, X, s_xy, s_h),
            "joint_baselines": fit_strip(frames, X, s_xy, s_h, baselines=base,
                                         baseline_sigma_km=BASELINE_SIGMA_KM)}
    out = {"n_craters": int(len(table)), "n_shared": fits["joint"].n_shared,
           "baseline_sigma_km": BASELINE_SIGMA_KM}
    for name, fit in fits.items():
        rows = {}
        for i, iid in enumerate(FRAMES):
            one = fit[i] if name == "alone" else fit
            k = 0 if name == "alone" else i
            R, C, P = one.R[k], one.C[k], one.position_cov(k)
            row = {}
            for rname, (Rr, Cr) in (("vs_reference", ref[iid]), ("vs_spice", spice[iid])):
                e = C - Cr
                row[rname] = {"err_km": float(np.linalg.norm(e)),
                              "att_deg": rotation_angle_deg(R, Rr),
                              "mahalanobis": float(np.sqrt(e @ np.linalg.solve(P, e)))}
            row["position_sigma_km"] = np.sqrt(np.diag(P)).tolist()
            row["rms_px"] = float(one.rms_px[k])
            rows[iid] = row
        out[name] = rows
    return out


def _score(fix: dict, R_ref, C_ref) -> dict:
    C = np.array(fix["position_km"])
    return {"err_km": float(np.linalg.norm(C - C_ref)),
            "att_deg": rotation_angle_deg(np.array(fix["cam_from_world_rotation"]), R_ref),
            "n_inliers": fix.get("n_inliers")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "real_fix_diagnostics.json"))
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="real_fix_diag_"))
    res: dict = {"setting": "sidecar priors, resect uncapped (max_position_sigma_gsd 1000)"}
    fixes, spice, ref, runs, metas = {}, {}, {}, {}, {}
    try:
        for iid in FRAMES:
            png = REPO / "sample_images" / f"{iid}.png"
            meta = REPO / "sample_images" / f"{iid}.json"
            code = cli_main(["run", str(png), "--out", str(tmp / "out"), "--to", "resect",
                             "--no-report", "--quiet", "--set",
                             "resect.max_position_sigma_gsd=1000"])
            run = tmp / "out" / iid
            runs[iid], metas[iid] = run, meta
            spice[iid] = _pose(REPO / "sample_images" / f"{iid}.truth.json")
            ref[iid] = _pose(REPO / "sample_images" / f"{iid}.wac_reference.json")
            fix = json.loads((_latest(run / "04_resect") / "fix.json").read_text())
            if code != 0 or fix.get("status") != "fixed":
                raise SystemExit(f"{iid}: the uncapped run did not fix ({fix.get('reason')})")
            fixes[iid] = fix
            ident = _latest(run / "03_identify")
            lines = (ident / "matches.csv").read_text().splitlines()
            loo = []
            for k in range(1, len(lines)):
                cut = tmp / "loo" / iid / f"{k}"
                shutil.copytree(ident, cut)
                (cut / "matches.csv").write_text("\n".join(lines[:k] + lines[k + 1:]) + "\n")
                # (re-association off: it would pair the dropped crater again at the pose)
                f = resect_direct(run, png, meta, cut / "resect", identify_dir=cut, **UNCAPPED,
                                  reassociate=False)
                row = {"dropped": lines[k].split(",")[1],
                       "was_inlier": lines[k].split(",")[2] == "1",
                       "status": f.get("status")}
                if f.get("status") == "fixed":
                    row.update(_score(f, *ref[iid]))
                loo.append(row)
            errs = [r["err_km"] for r in loo if "err_km" in r]
            res[iid] = {"all": _score(fix, *ref[iid]), "vs_spice": _score(fix, *spice[iid]),
                        "leave_one_out": loo,
                        "leave_one_out_err_km_range": [min(errs), max(errs)] if errs else None}
        A = orbit_axes(spice["AS15-M-0297"][1], spice["AS15-M-0298"][1])

        def on_axes(v):
            return dict(zip(("along", "cross", "radial"), np.asarray(v).tolist(), strict=True))

        for iid in FRAMES:
            C = np.array(fixes[iid]["position_km"])
            P = np.array(fixes[iid]["position_cov_km2"])
            res[iid]["orbit_axes_vs_reference_km"] = on_axes(A @ (C - ref[iid][1]))
            res[iid]["orbit_axes_sigma_km"] = on_axes(np.sqrt(np.diag(A @ P @ A.T)))
            res[iid]["orbit_axes_reference_minus_spice_km"] = on_axes(
                A @ (ref[iid][1] - spice[iid][1]))
        res["joint_fit"] = joint_fits(runs, metas, spice, ref)
        res["baselines"] = {}
        for a, b in zip(FRAMES[:-1], FRAMES[1:], strict=True):
            b_fix = np.array(fixes[b]["position_km"]) - np.array(fixes[a]["position_km"])
            b_spice = spice[b][1] - spice[a][1]
            b_ref = ref[b][1] - ref[a][1]
            Pb = np.array(fixes[a]["position_cov_km2"]) + np.array(fixes[b]["position_cov_km2"])
            d = b_fix - b_spice
            res["baselines"][f"{a}->{b}"] = {
                "spice_km": float(np.linalg.norm(b_spice)),
                "fixes_km": float(np.linalg.norm(b_fix)),
                "reference_km": float(np.linalg.norm(b_ref)),
                "fixes_minus_spice_km": on_axes(A @ d),
                "fixes_minus_spice_sigma_km": on_axes(np.sqrt(np.diag(A @ Pb @ A.T))),
                "fixes_minus_spice_mahalanobis": float(np.sqrt(d @ np.linalg.solve(Pb, d))),
                "reference_minus_spice_km": on_axes(A @ (b_ref - b_spice)),
                "note": "sigma from the two fixes' covariances summed (as if independent)"}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1) + "\n")
    for iid in FRAMES:
        r = res[iid]
        lo, hi = r["leave_one_out_err_km_range"]
        ax, sg = r["orbit_axes_vs_reference_km"], r["orbit_axes_sigma_km"]
        print(f"{iid}: {r['all']['err_km']:.2f} km, {r['all']['att_deg']:.3f} deg from the "
              f"reference; leave-one-out {lo:.2f}-{hi:.2f} km; along/cross/radial "
              f"{ax['along']:+.2f}/{ax['cross']:+.2f}/{ax['radial']:+.2f} km "
              f"(sigma {sg['along']:.2f}/{sg['cross']:.2f}/{sg['radial']:.2f})")
    j = res["joint_fit"]
    print(f"joint fit: {j['n_craters']} craters, {j['n_shared']} in more than one frame")
    for name in ("alone", "joint", "joint_baselines"):
        print(f"  {name:16s}" + "  ".join(
            f"{iid[-4:]} {r['vs_reference']['err_km']:.2f} km {r['vs_reference']['att_deg']:.3f}"
            f" deg (m {r['vs_reference']['mahalanobis']:.1f}, sigma "
            f"{max(r['position_sigma_km']):.2f})" for iid, r in j[name].items()))
    for pair, b in res["baselines"].items():
        print(f"baseline {pair}: SPICE {b['spice_km']:.3f} km, fixes {b['fixes_km']:.3f} km, "
              f"reference {b['reference_km']:.3f} km; fixes - SPICE along "
              f"{b['fixes_minus_spice_km']['along']:+.2f} km, "
              f"m = {b['fixes_minus_spice_mahalanobis']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
