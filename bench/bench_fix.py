"""Benchmark of stages ``identify`` + ``resect``: fix rate, wrong fixes, accuracy, consistency.

Suites (all seeded):

* ``tracking``: views of the real unified catalogue (``data/catalogue/unified.parquet``) from
  random places (|lat| <= 55, any longitude), 80-150 km altitude, yaw any, tilt 2 deg rms, the
  Apollo-like pinhole (1012 px, f = 672.2 px); detections = catalogue craters >= 8 px projected
  with 1 px noise, 85 % detected, 5 spurious; prior 5 km / 1 deg (per axis) off. Identify
  (tracking) + resect + integrity checks, with pycolmap and with the OpenCV USAC baseline.
* ``lost``: the same views, prior position 100 km off (sigma 100 km), attitude unknown.
* ``simulated``: images rendered by ``selenofix simulate suite highlands`` (the simulator's
  own priors and noise) through the whole pipeline; error against the simulator's truth.
* ``apollo``: the real Apollo 15 Metric frames of ``sample_images/`` through the whole pipeline
  (correct, detect, identify, resect), prior perturbed to 10 km / 1 deg off the SPICE pose of the
  ISIS cube; error against that SPICE pose.

Metrics: fix rate, wrong-fix rate (fixed with error > 5 sigma (Mahalanobis) or > 10 GSD),
median position error (m and GSD), median attitude error, median error / CRLB (norm of error
over sqrt(trace CRLB)), mean position NEES (expected 3), median time per image.

Usage::

    python bench/bench_fix.py --out bench/results/fix.json [--quick]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.catalogue import load_catalogue  # noqa: E402
from pipeline.identification import identify_lost, identify_tracking  # noqa: E402
from pipeline.resection import crlb_pose, integrity_checks, rotation_angle_deg  # noqa: E402
from pipeline.selenography import R_MOON_KM  # noqa: E402
from pipeline.synthetic_views import (  # noqa: E402
    intrinsics,
    perturb_pose,
    synthetic_view,
    view_pose,
)
from pipeline.triad_index import IndexParams, build_triad_index  # noqa: E402

W = H = 1012
F_PX = 672.2
K = intrinsics(F_PX, W, H)
METHODS = ("pycolmap", "opencv-usac_magsac")


def _views(cat_xyz, cat_d, n, rng):
    out = []
    while len(out) < n:
        lat, lon = rng.uniform(-55, 55), rng.uniform(-180, 180)
        alt = rng.uniform(80, 150)
        R, C = view_pose(lat, lon, alt, yaw_deg=rng.uniform(0, 360),
                         tilt_deg=rng.normal(0, 2, 2))
        up = C / np.linalg.norm(C)
        near = np.flatnonzero(cat_xyz @ up >= R_MOON_KM * np.cos(400 / R_MOON_KM))
        v = synthetic_view(cat_xyz[near], cat_d[near], R, C, K, width=W, height=H,
                           sigma_px=1.0, p_detect=0.85, n_spurious=5, rng=rng)
        out.append((v, near, alt))
    return out


def _score(res, v, near, cat_xyz, alt, prior, t_s, method):
    """One result row: status, errors, consistency."""
    row = {"method": method, "time_s": t_s, "n_detected": int(len(v.uv)),
           "n_catalogue_detected": int(np.count_nonzero(v.truth >= 0))}
    if not res:
        row.update(status="no_fix", reason=res.reason)
        return row
    est = res.pose
    pairs = res.pairs
    uv, X = v.uv[pairs[:, 0]], cat_xyz[near][pairs[:, 1]]
    gsd_km = alt / F_PX
    checks = integrity_checks(est, uv, X, K, width=W, height=H, sigma_px=1.0, **prior,
                              min_inliers=8, max_position_sigma_km=min(5.0, 2 * gsd_km))
    failed = [c.name for c in checks if not c.passed]
    err = est.center_km - v.C
    cov = est.cov[3:, 3:]
    m = float(np.sqrt(err @ np.linalg.solve(cov, err)))
    crlb = crlb_pose(X[est.inliers], K, est.R, est.t, sigma_px=1.0)
    row.update(
        status="no_fix" if failed else "fixed", reason=",".join(failed),
        n_inliers=est.n_inliers, err_m=float(np.linalg.norm(err) * 1000),
        err_gsd=float(np.linalg.norm(err) / gsd_km), att_deg=rotation_angle_deg(est.R, v.R),
        mahalanobis=m, nees=m * m, err_over_crlb=float(np.linalg.norm(err)
                                                       / np.sqrt(np.trace(crlb[3:, 3:]))),
        wrong=bool(m > 5 or np.linalg.norm(err) > 10 * gsd_km),
        correct_matches=float(np.mean(v.truth[pairs[est.inliers, 0]]
                                      == pairs[est.inliers, 1])),
    )
    return row


def _summary(rows):
    n = len(rows)
    fixed = [r for r in rows if r["status"] == "fixed"]

    def med(k):
        return float(np.median([r[k] for r in fixed])) if fixed else None

    rich = [r for r in rows if r["n_catalogue_detected"] >= 15]
    return {
        "n_images": n, "fix_rate": len(fixed) / n if n else 0.0,
        "n_images_15plus": len(rich),
        "fix_rate_15plus": (sum(r["status"] == "fixed" for r in rich) / len(rich)
                            if rich else None),
        "wrong_fixes": sum(r["wrong"] for r in fixed),
        "wrong_fix_rate": sum(r["wrong"] for r in fixed) / n if n else 0.0,
        "median_err_m": med("err_m"), "median_err_gsd": med("err_gsd"),
        "p95_err_m": float(np.percentile([r["err_m"] for r in fixed], 95)) if fixed else None,
        "median_att_deg": med("att_deg"), "median_err_over_crlb": med("err_over_crlb"),
        "mean_nees": float(np.mean([r["nees"] for r in fixed])) if fixed else None,
        "median_time_s": float(np.median([r["time_s"] for r in rows])),
        "p95_time_s": float(np.percentile([r["time_s"] for r in rows], 95)),
        "no_fix_reasons": sorted({r.get("reason", "") for r in rows
                                  if r["status"] == "no_fix"})[:10],
    }


def suite_tracking(cat_xyz, cat_d, n, seed):
    rng = np.random.default_rng(seed)
    rows = {m: [] for m in METHODS}
    for k, (v, near, alt) in enumerate(_views(cat_xyz, cat_d, n, rng)):
        Rp, Cp = perturb_pose(v.R, v.C, position_sigma_km=5.0, attitude_sigma_deg=1.0, rng=rng)
        prior = dict(prior_center_km=Cp, prior_position_sigma_km=5.0, prior_R=Rp,
                     prior_attitude_sigma_deg=1.0)
        for m in METHODS:
            t0 = time.perf_counter()
            res = identify_tracking(v.uv, v.diameter_px, cat_xyz[near], cat_d[near], K,
                                    width=W, height=H, prior_R=Rp, prior_C=Cp,
                                    position_sigma_km=5.0, attitude_sigma_deg=1.0,
                                    min_inliers=8, method=m, seed=k)
            rows[m].append(_score(res, v, near, cat_xyz, alt, prior,
                                  time.perf_counter() - t0, m))
    return rows


def suite_lost(cat_xyz, cat_d, n, seed):
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    index = build_triad_index(cat_xyz, cat_d, params=IndexParams())
    t_index = time.perf_counter() - t0
    rows = []
    for k, (v, near, alt) in enumerate(_views(cat_xyz, cat_d, n, rng)):
        Cp = v.C + rng.normal(0, 100.0, 3)
        prior = dict(prior_center_km=Cp, prior_position_sigma_km=100.0)
        t0 = time.perf_counter()
        res = identify_lost(v.uv, v.diameter_px, cat_xyz, cat_d, K, index, width=W, height=H,
                            prior_C=Cp, position_sigma_km=100.0, min_inliers=8, seed=k)
        dt = time.perf_counter() - t0
        # express the pairs in the 'near' rows for scoring
        if res:
            pos = {c: i for i, c in enumerate(near)}
            keep = np.array([p[1] in pos for p in res.pairs])
            res.pairs = np.c_[res.pairs[keep, 0], [pos[c] for c in res.pairs[keep, 1]]] \
                .astype(int).reshape(-1, 2)
            res.pose.inliers = res.pose.inliers[keep]
            res.inlier = res.inlier[keep]
        rows.append(_score(res, v, near, cat_xyz, alt, prior, dt, "pycolmap"))
    return rows, {"n_triads": len(index), "build_s": t_index}


def _latest(stage_dir: Path) -> Path:
    """A stage's current version directory (``latest`` is a link or a one-line file)."""
    link = stage_dir / "latest"
    return link if link.is_dir() else stage_dir / link.read_text().strip()


def _latest_file(image_dir: Path, stage: str, name: str) -> Path | None:
    try:
        f = _latest(next(image_dir.glob(stage))) / name
    except (StopIteration, OSError):
        return None
    return f if f.is_file() else None


def spice_residuals(run_dir: Path, image_id: str, camera, R, C, sun_azimuth_deg: float) -> dict:
    """Matched detections against the reference pose: detected minus projected (raw pixels).

    The mean vector (px), its components along and across the Sun's image direction, its
    correlation with the detected diameter, and a least-squares split of the residuals into a
    common shift plus a common height of the catalogue centres (km): the systematic pattern
    that no pose fitted to the same craters can show in its own residuals.
    """
    from pipeline.camera import Pose, project_world
    from stages._fix_inputs import read_craters, read_matches

    uv, dpx = read_craters(_latest_file(run_dir, "02_detect", "craters.csv"))
    rows, ids, inl = read_matches(_latest_file(run_dir, "03_identify", "matches.csv"))
    cat = load_catalogue(REPO / "data" / "catalogue" / "unified.parquet")
    where = {c: k for k, c in enumerate(cat.column("id"))}
    keep = [k for k in range(len(ids)) if inl[k] and ids[k] in where]
    X = cat.xyz_km[[where[ids[k]] for k in keep]]
    det = uv[rows[keep]]
    pose = Pose.from_center(R, C)
    proj = project_world(camera, pose, X)[0]
    r = det - proj
    az = np.radians(sun_azimuth_deg)
    s = np.array([np.cos(az), np.sin(az)])
    m = r.mean(axis=0)
    up = X / np.linalg.norm(X, axis=1, keepdims=True)
    g = project_world(camera, pose, X + up)[0] - proj  # px per km of common height
    A = np.column_stack([np.tile([1.0, 0.0], len(X)), np.tile([0.0, 1.0], len(X)),
                         g.reshape(-1)])
    coef, *_ = np.linalg.lstsq(A, r.reshape(-1), rcond=None)
    e = r.reshape(-1) - A @ coef
    along = r @ s
    return {"n": len(keep), "rms_px": float(np.sqrt(np.mean(np.sum(r**2, axis=1)))),
            "mean_px": m.tolist(), "mean_norm_px": float(np.hypot(*m)),
            "mean_direction_deg": float(np.degrees(np.arctan2(m[1], m[0]))),
            "sun_azimuth_deg": float(sun_azimuth_deg),
            "along_sun_px": float(along.mean()),
            "across_sun_px": float(np.mean(r @ np.array([-s[1], s[0]]))),
            "corr_along_sun_vs_diameter": float(np.corrcoef(along, dpx[rows[keep]])[0, 1]),
            "fit_shift_px": coef[:2].tolist(), "fit_common_height_km": float(coef[2]),
            "rms_after_fit_px": float(np.sqrt(np.mean(np.sum(e.reshape(-1, 2)**2, axis=1))))}


def _score_fix(fix: dict, R, C, gsd_km: float) -> dict:
    Cf = np.array(fix["position_km"])
    cov = np.array(fix["position_cov_km2"])
    e = Cf - C
    m = float(np.sqrt(e @ np.linalg.solve(cov, e)))
    return {"err_km": float(np.linalg.norm(e)), "err_gsd": float(np.linalg.norm(e) / gsd_km),
            "err_cam_km": (R @ e).tolist(),
            "att_deg": rotation_angle_deg(np.array(fix["cam_from_world_rotation"]), R),
            "mahalanobis": m, "sigma_km": fix.get("position_sigma_km"),
            "wrong": bool(m > 5 or np.linalg.norm(e) > 10 * gsd_km)}


def suite_apollo(position_km=10.0, attitude_deg=1.0, seed=0):
    """The real frames through the whole pipeline; error against the ISIS SPICE pose.

    Each frame is run with the default resect settings, then resect alone again with the
    ``position_sigma`` cap lifted (``uncapped``: what the estimate and its covariance are) and
    with the systematic nuisances off (``plain``: the model before them)."""
    from scipy.spatial.transform import Rotation

    from pipeline.camera import camera_from_sidecar
    from pipeline.cli import main as cli_main
    from pipeline.runner import run_image  # noqa: F401  (fails early when absent)

    rng = np.random.default_rng(seed)
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_fix_"))
    variants = {"default": [], "uncapped": ["--set", "resect.max_position_sigma_gsd=1000"],
                "plain": ["--set", "resect.bias_sigma_px=0", "--set",
                          "resect.height_sigma_km=0"]}
    try:
        for img in sorted((REPO / "sample_images").glob("AS15-M-*.truth.json")):
            iid = img.name.split(".")[0]
            truth = json.loads(img.read_text())
            meta = json.loads((REPO / "sample_images" / f"{iid}.json").read_text())
            R, C = np.array(truth["cam_from_world_rotation"]), np.array(truth["position_km"])
            d = rng.normal(size=3)
            Cp = C + position_km * d / np.linalg.norm(d)
            ax = rng.normal(size=3)
            Rp = Rotation.from_rotvec(np.radians(attitude_deg) * ax / np.linalg.norm(ax)) \
                .as_matrix() @ R
            meta["prior"].update(position_km=Cp.tolist(), cam_from_world_rotation=Rp.tolist(),
                                 position_sigma_km=position_km, attitude_sigma_deg=attitude_deg)
            mp = tmp / f"{iid}.json"
            mp.write_text(json.dumps(meta))
            row = {"image_id": iid}
            for name, extra in variants.items():
                t0 = time.perf_counter()
                args = ["run", str(REPO / "sample_images" / f"{iid}.png"), "--meta", str(mp),
                        "--out", str(tmp / "out"), "--to", "resect", "--no-report", "--quiet",
                        *extra]
                if name != "default":
                    args += ["--from", "resect"]
                code = cli_main(args)
                dt = time.perf_counter() - t0
                fix_path = _latest_file(tmp / "out" / iid, "04_resect", "fix.json")
                fix = json.loads(fix_path.read_text()) if fix_path else {}
                v = {"exit": code, "status": fix.get("status"), "reason": fix.get("reason", ""),
                     "time_s_pipeline": dt, "n_detected": fix.get("n_detected"),
                     "n_inliers": fix.get("n_inliers"), "rms_px": fix.get("reprojection_rms_px"),
                     "crlb_sigma_km": fix.get("crlb_position_sigma_km")}
                if fix.get("status") == "fixed":
                    v.update(_score_fix(fix, R, C, fix["gsd_nadir_km"]))
                row[name] = v
            try:
                dj = json.loads(_latest_file(tmp / "out" / iid, "02_detect", "detect.json")
                                .read_text())
                row["spice_residuals"] = spice_residuals(
                    tmp / "out" / iid, iid, camera_from_sidecar(meta["camera"]), R, C,
                    dj["sun_azimuth_deg"])
            except (AttributeError, TypeError, KeyError, ValueError) as exc:
                row["spice_residuals"] = {"error": f"{type(exc).__name__}: {exc}"}
            rows.append(row)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


# The simulator's measured systematics (docs/resect.md): common detector offset <= 0.5 px,
# rim plane 0.02 D above the catalogue height: the nuisance priors for the rendered suite.
SIM_NUISANCE = ["--set", "resect.bias_sigma_px=0.5", "--set", "resect.height_sigma_km=0.1"]


def suite_simulated(name: str, n: int, seed: int):
    """Rendered images of a simulator suite through the whole pipeline; error vs truth.

    Resect runs with the default (real-frame) systematic model and again with the priors
    measured on the simulator (``SIM_NUISANCE``) and with none (``plain``)."""
    from pipeline.cli import main as cli_main

    variants = {"default": [], "sim_nuisance": SIM_NUISANCE,
                "plain": ["--set", "resect.bias_sigma_px=0", "--set",
                          "resect.height_sigma_km=0"]}
    rows = {k: [] for k in variants}
    tmp = Path(tempfile.mkdtemp(prefix="bench_fix_sim_"))
    try:
        cli_main(["simulate", "suite", name, "--n", str(n), "--seed", str(seed), "--out",
                  str(tmp / "img")])
        for png in sorted((tmp / "img").glob(f"{name}-*.png")):
            iid = png.stem
            truth = json.loads((tmp / "img" / f"{iid}.truth.json").read_text())
            gsd = truth["gsd_km"]["centre"]
            R = np.array(truth["cam_from_world_rotation"])
            C = np.array(truth["position_km"])
            for vname, extra in variants.items():
                t0 = time.perf_counter()
                args = ["run", str(png), "--out", str(tmp / "out"), "--to", "resect",
                        "--no-report", "--quiet", *extra]
                if vname != "default":
                    args += ["--from", "resect"]
                cli_main(args)
                dt = time.perf_counter() - t0
                fp = _latest_file(tmp / "out" / iid, "04_resect", "fix.json")
                if fp is None:
                    fp = tmp / "out" / iid / "fix.json"
                fix = json.loads(fp.read_text()) if fp.is_file() else {}
                row = {"image_id": iid, "status": fix.get("status"), "time_s_pipeline": dt,
                       "reason": fix.get("reason", "")[:120], "gsd_m": gsd * 1000,
                       "n_truth_craters": len(truth.get("craters", [])),
                       "n_inliers": fix.get("n_inliers")}
                if fix.get("status") == "fixed":
                    row.update(_score_fix(fix, R, C, gsd))
                    row["err_m"] = row["err_km"] * 1000
                rows[vname].append(row)
                if vname == "default" and not (tmp / "out" / iid / "04_resect").is_dir():
                    for other in list(variants)[1:]:  # stopped before resect: same outcome
                        rows[other].append(dict(row))
                    break
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = {"suite": name}
    for vname, rr in rows.items():
        fixed = [r for r in rr if r["status"] == "fixed"]
        out[vname] = {
            "n_images": len(rr), "fix_rate": len(fixed) / len(rr) if rr else 0.0,
            "wrong_fixes": sum(r["wrong"] for r in fixed),
            "median_err_m": float(np.median([r["err_m"] for r in fixed])) if fixed else None,
            "median_err_gsd": float(np.median([r["err_gsd"] for r in fixed])) if fixed else None,
            "median_att_deg": float(np.median([r["att_deg"] for r in fixed])) if fixed else None,
            "mean_nees": float(np.mean([r["mahalanobis"] ** 2 for r in fixed]))
            if fixed else None,
            "rows": rr}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "fix.json"))
    ap.add_argument("--quick", action="store_true", help="small suites (< 60 s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    n_track, n_lost = (30, 8) if args.quick else (200, 50)
    cat = load_catalogue(REPO / "data" / "catalogue" / "unified.parquet")
    xyz = cat.xyz_km
    dkm = np.asarray(cat.column("diameter_km"), float)
    t0 = time.perf_counter()
    res = {"quick": args.quick, "seed": args.seed, "catalogue_rows": len(cat)}
    tr = suite_tracking(xyz, dkm, n_track, args.seed)
    res["tracking"] = {m: _summary(r) for m, r in tr.items()}
    p, o = res["tracking"]["pycolmap"], res["tracking"]["opencv-usac_magsac"]
    res["tracking"]["ratio_pycolmap_over_opencv"] = {
        k: (p[k] / o[k] if p[k] and o[k] else None)
        for k in ("median_err_m", "median_time_s", "fix_rate")}
    lost_rows, lost_info = suite_lost(xyz, dkm, n_lost, args.seed + 1)
    res["lost"] = {**_summary(lost_rows), **lost_info}
    try:
        res["simulated"] = suite_simulated("highlands", 1 if args.quick else 12, args.seed)
    except Exception as exc:  # noqa: BLE001 - needs the simulator and the detect stage
        res["simulated"] = {"error": f"{type(exc).__name__}: {exc}"}
    try:
        res["apollo"] = suite_apollo(seed=args.seed)
    except Exception as exc:  # noqa: BLE001 - the real suite needs the other stages
        res["apollo"] = {"error": f"{type(exc).__name__}: {exc}"}
    res["elapsed_s"] = time.perf_counter() - t0
    res["rows"] = {"tracking": tr, "lost": lost_rows}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=float))
    show = {k: v for k, v in res.items() if k != "rows"}
    print(json.dumps(show, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
