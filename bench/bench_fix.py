"""Benchmark of stages ``identify`` + ``resect``: fix rate, wrong fixes, accuracy, consistency.

Suites (all seeded; identify runs with the configured ``identify`` section):

* ``tracking``: views of the real unified catalogue (``data/catalogue/unified.parquet``) from
  random places (|lat| <= 55, any longitude), 80-150 km altitude, yaw any, tilt 2 deg rms, the
  Apollo-like pinhole (1012 px, f = 672.2 px); detections = catalogue craters >= 8 px projected
  with 1 px noise, 85 % detected, 5 spurious; prior 5 km / 1 deg (per axis) off. Identify
  (tracking) + resect + integrity checks, with pycolmap and with the OpenCV USAC baseline.
* ``tracking_15plus``: the same, views drawn until 200 have >= 15 catalogue craters detected
  (``n_views_drawn`` says how many were drawn). ``tracking_15plus_noise``: the same views
  (pycolmap) with the detection noise at 0.5 and 2 px instead of 1 (``NOISE_SWEEP_PX``),
  configured as such, and 2 px configured as 1 px. ``tracking_15plus_heldout``: 1,000 more
  such views from another seed (``--n-heldout``), none of which was looked at while identify
  and resect were developed (identify version 9 was made on the views of
  ``tracking_15plus``): the fix rate with a tighter interval.
* ``lost`` / ``lost_15plus``: the same views, prior position 100 km off (sigma 100 km),
  attitude unknown.
* ``simulated``: images rendered by ``selenofix simulate suite highlands`` and ``maria``
  through detect and identify, then resect alone under several settings (``SIM_VARIANTS``:
  version 2, the default, the default with ``configs/simulator.yaml``, that with the
  ``position_sigma`` cap lifted, and that with OpenCV's USAC MAGSAC++ for the RANSAC, the
  baseline); error against the simulator's truth. ``simulated_trn`` /
  ``simulated_trn_dense``: the same for the navigation suites ``trn`` (GSD 150-400 m,
  |lat| <= 55) and ``trn_dense`` (60-150 m over the D >= 1 km Wang tile), the simulator's own
  2 km / 0.3 deg priors.
* ``apollo``: the real Apollo 15 Metric frames of ``sample_images/`` through the whole pipeline
  (correct, detect, identify, resect), prior perturbed to 10 km / 1 deg off the SPICE pose of the
  ISIS cube, under the default, uncapped, the version-2 nuisances and the OpenCV baseline;
  error against that SPICE pose and against the WAC-registered reference.

Every no-fix is counted by its reason (the failed check, or identify's failing step) and by
the number of catalogue craters detected in the view (``by_seen``).

Metrics: fix rate, wrong-fix rate (fixed with error > 5 sigma (Mahalanobis) or > 10 GSD),
median position error (m and GSD), median attitude error, median error / CRLB (norm of error
over sqrt(trace CRLB)), mean position NEES (expected 3), median and p95 time per image; on
the rendered suites also the median and p95 of the identify stage's own time (its manifest's
``elapsed_s``, files and debug picture included: ``*_identify_stage_s``).

Usage::

    python bench/bench_fix.py --out bench/results/fix.json [--quick] [--sim-cache DIR]
        [--n-sim N] [--n-trn N] [--n-trn-dense N] [--no-apollo]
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

from pipeline.catalogue.catalogue import load_catalogue  # noqa: E402
from pipeline.evaluate.synthetic_views import (  # noqa: E402
    intrinsics,
    perturb_pose,
    synthetic_view,
    view_pose,
)
from pipeline.geometry.selenography import R_MOON_KM  # noqa: E402
from pipeline.identify.identification import identify_lost, identify_tracking  # noqa: E402
from pipeline.identify.triad_index import IndexParams, build_triad_index  # noqa: E402
from pipeline.resect.resection import (  # noqa: E402
    crlb_pose,
    integrity_checks,
    project_points,
    rotation_angle_deg,
)

W = H = 1012
F_PX = 672.2
K = intrinsics(F_PX, W, H)
METHODS = ("pycolmap", "opencv-usac_magsac")


NOISE_SWEEP_PX = (0.5, 2.0)


def _views(cat_xyz, cat_d, n, rng, *, min_seen: int = 0, noise_px: float = 1.0):
    """``n`` random views (see the module docstring) with ``noise_px`` of detection noise per
    axis; with ``min_seen``, views in which fewer catalogue craters are detected are drawn
    again (their count is ``_views.n_drawn``). The draws do not depend on ``noise_px``."""
    out = []
    n_drawn = 0
    while len(out) < n:
        lat, lon = rng.uniform(-55, 55), rng.uniform(-180, 180)
        alt = rng.uniform(80, 150)
        R, C = view_pose(lat, lon, alt, yaw_deg=rng.uniform(0, 360),
                         tilt_deg=rng.normal(0, 2, 2))
        up = C / np.linalg.norm(C)
        near = np.flatnonzero(cat_xyz @ up >= R_MOON_KM * np.cos(400 / R_MOON_KM))
        v = synthetic_view(cat_xyz[near], cat_d[near], R, C, K, width=W, height=H,
                           sigma_px=noise_px, p_detect=0.85, n_spurious=5, rng=rng)
        n_drawn += 1
        if np.count_nonzero(v.truth >= 0) >= min_seen:
            out.append((v, near, alt))
    _views.n_drawn = n_drawn
    return out


SEEN_BINS = ((0, 8, "<8"), (8, 12, "8-11"), (12, 15, "12-14"), (15, 10**9, ">=15"))


def _reason_key(reason: str) -> str:
    """A no-fix reason without its numbers: the failed check(s) or identify's failing step."""
    import re

    if not reason:
        return "?"
    key = re.sub(r"\d+(\.\d+)?(e-?\d+)?", "N", reason)
    return key.split(" (")[0] if key.startswith("guided") else key


def _breakdown(rows) -> dict:
    """Outcomes by the number of catalogue craters detected (``seen``): fixed, and each
    normalised no-fix reason with its count."""
    out = {}
    for lo, hi, name in SEEN_BINS:
        rr = [r for r in rows if lo <= r["n_catalogue_detected"] < hi]
        reasons: dict[str, int] = {}
        for r in rr:
            if r["status"] != "fixed":
                k = _reason_key(r.get("reason", ""))
                reasons[k] = reasons.get(k, 0) + 1
        out[name] = {"n": len(rr), "fixed": sum(r["status"] == "fixed" for r in rr),
                     "no_fix": dict(sorted(reasons.items(), key=lambda kv: -kv[1]))}
    return out


def _score(res, v, near, cat_xyz, alt, prior, t_s, method, *, noise_px: float = 1.0,
           configured_px: float | None = None):
    """One result row: status, errors, consistency (integrity checks at the configured noise
    ``configured_px``, default ``noise_px``; the CRLB at the true ``noise_px``)."""
    configured_px = noise_px if configured_px is None else configured_px
    row = {"method": method, "time_s": t_s, "n_detected": int(len(v.uv)),
           "n_catalogue_detected": int(np.count_nonzero(v.truth >= 0))}
    if not res:
        row.update(status="no_fix", reason=res.reason)
        return row
    est = res.pose
    pairs = res.pairs
    uv, X = v.uv[pairs[:, 0]], cat_xyz[near][pairs[:, 1]]
    gsd_km = alt / F_PX
    checks = integrity_checks(est, uv, X, K, width=W, height=H, sigma_px=configured_px, **prior,
                              min_inliers=8, max_position_sigma_km=min(5.0, 2 * gsd_km))
    failed = [c.name for c in checks if not c.passed]
    err = est.center_km - v.C
    cov = est.cov[3:, 3:]
    m = float(np.sqrt(err @ np.linalg.solve(cov, err)))
    crlb = crlb_pose(X[est.inliers], K, est.R, est.t, sigma_px=noise_px)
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


def rate_ci(k: int, n: int) -> dict:
    """95 % intervals of a rate of ``k`` in ``n`` images (:func:`scipy.stats.binomtest`):
    ``ci95``, Wilson's score interval; ``upper95``, the exact (Clopper-Pearson) one-sided
    upper bound, the one to quote for a count of wrong fixes (0 of 200: 1.5 %)."""
    from scipy.stats import binomtest

    if n <= 0:
        return {"ci95": [None, None], "upper95": None}
    t = binomtest(int(k), int(n))
    ci = t.proportion_ci(confidence_level=0.95, method="wilson")
    up = t.proportion_ci(confidence_level=0.90, method="exact").high  # one-sided 95 %
    return {"ci95": [float(ci.low), float(ci.high)], "upper95": float(up)}


def _summary(rows):
    n = len(rows)
    fixed = [r for r in rows if r["status"] == "fixed"]

    def med(k):
        return float(np.median([r[k] for r in fixed])) if fixed else None

    rich = [r for r in rows if r["n_catalogue_detected"] >= 15]
    n_rich_fixed = sum(r["status"] == "fixed" for r in rich)
    n_wrong = sum(r["wrong"] for r in fixed)
    return {
        "n_images": n, "fix_rate": len(fixed) / n if n else 0.0,
        "fix_rate_ci95": rate_ci(len(fixed), n)["ci95"],
        "n_images_15plus": len(rich),
        "fix_rate_15plus": n_rich_fixed / len(rich) if rich else None,
        "fix_rate_15plus_ci95": rate_ci(n_rich_fixed, len(rich))["ci95"],
        "wrong_fixes": n_wrong,
        "wrong_fix_rate": n_wrong / n if n else 0.0,
        "wrong_fix_rate_upper95": rate_ci(n_wrong, n)["upper95"],
        "median_err_m": med("err_m"), "median_err_gsd": med("err_gsd"),
        "p95_err_m": float(np.percentile([r["err_m"] for r in fixed], 95)) if fixed else None,
        "median_att_deg": med("att_deg"), "median_err_over_crlb": med("err_over_crlb"),
        "mean_nees": float(np.mean([r["nees"] for r in fixed])) if fixed else None,
        "median_time_s": float(np.median([r["time_s"] for r in rows])),
        "p95_time_s": float(np.percentile([r["time_s"] for r in rows], 95)),
        "by_seen": _breakdown(rows),
    }


def _identify_cfg():
    """The configured ``identify`` section: the suites run with the stage's own settings."""
    from pipeline.run.registry import load_settings

    return load_settings().section("identify")


def suite_tracking(cat_xyz, cat_d, n, seed, *, methods=METHODS, min_seen: int = 0,
                   noise_px: float = 1.0, configured_px: float | None = None):
    """Tracking mode (prior 5 km / 1 deg) on ``n`` views (with >= ``min_seen`` craters seen)
    whose detections have ``noise_px`` of noise; identify (its ``gate_sigma_px`` and the
    inlier threshold that follows from it) and the integrity checks assume ``configured_px``
    (default: ``noise_px``, a user who configured the noise of the detections right). The
    detections are projected centres: no rim-ellipse offset."""
    import dataclasses

    configured_px = noise_px if configured_px is None else configured_px
    opts = dataclasses.replace(_identify_cfg(), gate_sigma_px=configured_px).options()
    rng = np.random.default_rng(seed)
    rows = {m: [] for m in methods}
    views = _views(cat_xyz, cat_d, n, rng, min_seen=min_seen, noise_px=noise_px)
    for k, (v, near, alt) in enumerate(views):
        Rp, Cp = perturb_pose(v.R, v.C, position_sigma_km=5.0, attitude_sigma_deg=1.0, rng=rng)
        prior = dict(prior_center_km=Cp, prior_position_sigma_km=5.0, prior_R=Rp,
                     prior_attitude_sigma_deg=1.0)
        for m in methods:
            t0 = time.perf_counter()
            match = dataclasses.replace(opts.match, method=m, seed=k, rim_centre=False)
            res = identify_tracking(v.uv, v.diameter_px, cat_xyz[near], cat_d[near], K,
                                    width=W, height=H, prior_R=Rp, prior_C=Cp,
                                    position_sigma_km=5.0, attitude_sigma_deg=1.0,
                                    options=opts.tracking, match=match)
            rows[m].append(_score(res, v, near, cat_xyz, alt, prior,
                                  time.perf_counter() - t0, m, noise_px=noise_px,
                                  configured_px=configured_px))
    return rows, {"n_views_drawn": _views.n_drawn}


def suite_lost(cat_xyz, cat_d, n, seed, *, index=None, min_seen: int = 0):
    """Lost-in-space (prior 100 km, attitude unknown) with the stage's ``lost_*`` settings
    (the detections are projected centres: no rim-ellipse offset)."""
    import dataclasses

    opts = _identify_cfg().options()
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    if index is None:
        index = build_triad_index(cat_xyz, cat_d, params=IndexParams())
    t_index = time.perf_counter() - t0
    rows = []
    views = _views(cat_xyz, cat_d, n, rng, min_seen=min_seen)
    for k, (v, near, alt) in enumerate(views):
        Cp = v.C + rng.normal(0, 100.0, 3)
        prior = dict(prior_center_km=Cp, prior_position_sigma_km=100.0)
        t0 = time.perf_counter()
        match = dataclasses.replace(opts.match, seed=k, rim_centre=False)
        res = identify_lost(v.uv, v.diameter_px, cat_xyz, cat_d, K, index, width=W, height=H,
                            prior_C=Cp, position_sigma_km=100.0, options=opts.lost,
                            match=match)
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
    return rows, {"n_triads": len(index), "build_s": t_index, "n_views_drawn": _views.n_drawn}, \
        index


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


def _time_stats(times, name: str) -> dict:
    """``median_<name>`` and ``p95_<name>`` of the known ``times`` (None when none)."""
    t = [x for x in times if x is not None]
    return {f"median_{name}": float(np.median(t)) if t else None,
            f"p95_{name}": float(np.percentile(t, 95)) if t else None}


def resect_direct(run_dir: Path, image_path: Path, meta_path: Path, out_dir: Path,
                  identify_dir: Path | None = None, **overrides) -> dict:
    """Stage ``resect`` alone on a run's saved detect/identify outputs; its ``fix.json``.

    ``identify_dir`` replaces the run's identify output (e.g. a copy with a match removed).
    ``overrides`` replace fields of the configured ``resect`` section; a key the section
    does not have yet (read by the stage with ``getattr``) is set on the instance, so that
    candidate settings can be measured before they are config keys.
    """
    import dataclasses

    from pipeline.core.config import resolve_resource
    from pipeline.io.sidecar import load_sidecar
    from pipeline.run.registry import load_settings
    from pipeline.run.stage import StageContext
    from stages.resect import Resect

    settings = load_settings()
    cfg = settings.section("resect")
    names = {f.name for f in dataclasses.fields(cfg)}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if k in names})
    for k, v in overrides.items():
        if k not in names:
            object.__setattr__(cfg, k, v)
    out_dir.mkdir(parents=True, exist_ok=True)
    ctx = StageContext(
        image_id=image_path.stem, image_path=image_path, meta_path=meta_path,
        sidecar=load_sidecar(meta_path), config=cfg, settings=settings,
        inputs={"detect": _latest(run_dir / "02_detect"),
                "identify": identify_dir or _latest(run_dir / "03_identify")},
        out=out_dir, resources={"catalogue": resolve_resource(settings.catalogue.path),
                                "image": image_path, "meta": meta_path})
    Resect().run(ctx)
    return json.loads((out_dir / "fix.json").read_text())


def spice_residuals(run_dir: Path, image_id: str, camera, R, C, sun_azimuth_deg: float) -> dict:
    """Matched detections against the reference pose: detected minus projected (raw pixels).

    The mean vector (px), its components along and across the Sun's image direction, its
    correlation with the detected diameter, and a least-squares split of the residuals into a
    common shift plus a common height of the catalogue centres (km): the systematic pattern
    that no pose fitted to the same craters can show in its own residuals.
    """
    from pipeline.geometry.camera import Pose, project_world
    from pipeline.io.stagefiles import read_craters, read_matches

    uv, dpx = read_craters(_latest_file(run_dir, "02_detect", "craters.csv"))
    rows, ids, inl = read_matches(_latest_file(run_dir, "03_identify", "matches.csv"))
    cat = load_catalogue(REPO / "data" / "catalogue" / "unified.parquet")
    found = cat.rows_of_ids(ids)
    keep = np.flatnonzero(inl & (found >= 0))
    X = cat.xyz_km[found[keep]]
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
            "err_over_crlb": (float(np.linalg.norm(e) / np.sqrt(np.trace(
                np.array(fix["crlb_position_km"])))) if fix.get("crlb_position_km") else None),
            "wrong": bool(m > 5 or np.linalg.norm(e) > 10 * gsd_km)}


def suite_apollo(position_km=10.0, attitude_deg=1.0, seed=0, n_draws: int = 5,
                 lost: bool = False):
    """The real frames through the whole pipeline; error against the ISIS SPICE pose.

    Each frame is run ``n_draws`` times, from priors drawn ``position_km`` and
    ``attitude_deg`` off its SPICE pose in random directions (seeded by ``seed``, the frame
    and the draw, so a frame's draws do not depend on which other frames there are), with the
    default resect settings, then resect alone again with the ``position_sigma`` cap lifted
    (``uncapped``: what the estimate and its covariance are), with the version-2 systematic
    nuisances (8 px, 1 km, uncapped) and with OpenCV's RANSAC. Each fix is scored against
    SPICE and against the WAC-registered reference (``sample_images/*.wac_reference.json``).

    ``lost``: lost in space instead. The prior is ``position_km`` off along the surface in a
    random direction with that sigma, and its attitude is unknown: a uniformly random
    rotation, sigma 180 deg. Stage ``detect`` then takes the Sun's azimuth from the image.
    Only the default and uncapped resects are run."""
    from pipeline.cli.main import main as cli_main
    from pipeline.geometry.camera import camera_from_sidecar
    from pipeline.run.runner import run_image  # noqa: F401  (fails early when absent)

    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_fix_"))
    variants = {"default": [], "uncapped": ["--set", "resect.max_position_sigma_gsd=1000"],
                "nuisance_8px_1km": ["--set", "resect.bias_sigma_px=8", "--set",
                                     "resect.height_sigma_km=1", "--set",
                                     "resect.max_position_sigma_gsd=1000"],
                "opencv": ["--set", "resect.method=opencv-usac_magsac"]}
    try:
        frames = [(img, k) for img in sorted((REPO / "sample_images").glob("AS15-M-*.truth.json"))
                  for k in range(n_draws)]
        for img, draw in frames:
            iid = img.name.split(".")[0]
            rng = np.random.default_rng([seed, int(iid.rsplit("-", 1)[1]), draw]
                                        + ([1] if lost else []))
            truth = json.loads(img.read_text())
            meta = json.loads((REPO / "sample_images" / f"{iid}.json").read_text())
            R, C = np.array(truth["cam_from_world_rotation"]), np.array(truth["position_km"])
            Cp, Rp, att_sigma = draw_prior(R, C, rng, position_km=position_km,
                                           attitude_deg=attitude_deg, lost=lost)
            meta["prior"].update(position_km=Cp.tolist(), cam_from_world_rotation=Rp.tolist(),
                                 position_sigma_km=position_km, attitude_sigma_deg=att_sigma)
            mp = tmp / f"{iid}-{draw}.json"
            mp.write_text(json.dumps(meta))
            out_dir = tmp / f"out-{draw}"
            row = {"image_id": iid, "draw": draw}
            ref_path = REPO / "sample_images" / f"{iid}.wac_reference.json"
            ref = json.loads(ref_path.read_text()) if ref_path.exists() else None
            for name, extra in variants.items():
                if lost and name not in ("default", "uncapped"):
                    continue
                t0 = time.perf_counter()
                args = ["run", str(REPO / "sample_images" / f"{iid}.png"), "--meta", str(mp),
                        "--out", str(out_dir), "--to", "resect", "--no-report", "--quiet",
                        *extra]
                if name != "default":
                    args += ["--from", "resect"]
                code = cli_main(args)
                dt = time.perf_counter() - t0
                fix_path = _latest_file(out_dir / iid, "04_resect", "fix.json")
                fix = json.loads(fix_path.read_text()) if fix_path else {}
                v = {"exit": code, "status": fix.get("status"), "reason": fix.get("reason", ""),
                     "time_s_pipeline": dt, "n_detected": fix.get("n_detected"),
                     "n_inliers": fix.get("n_inliers"), "rms_px": fix.get("reprojection_rms_px"),
                     "crlb_sigma_km": fix.get("crlb_position_sigma_km")}
                if fix.get("status") == "fixed":
                    v.update(_score_fix(fix, R, C, fix["gsd_nadir_km"]))
                    if ref is not None:  # the independent WAC-registered pose (real-frames.md)
                        v["vs_wac_reference"] = _score_fix(
                            fix, np.array(ref["cam_from_world_rotation"]),
                            np.array(ref["position_km"]), fix["gsd_nadir_km"])
                row[name] = v
            if draw == 0 and not lost:
                try:
                    dj = json.loads(_latest_file(out_dir / iid, "02_detect", "detect.json")
                                    .read_text())
                    row["spice_residuals"] = spice_residuals(
                        out_dir / iid, iid, camera_from_sidecar(meta["camera"]), R, C,
                        dj["sun_azimuth_deg"])
                except (AttributeError, TypeError, KeyError, ValueError) as exc:
                    row["spice_residuals"] = {"error": f"{type(exc).__name__}: {exc}"}
            rows.append(row)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


def _apollo_stats(rows, variant: str) -> dict:
    """Trials, fixes and the fixes' errors of one variant over ``rows`` of suite_apollo."""
    fx = [r[variant] for r in rows if r[variant].get("status") == "fixed"]
    w = [f["vs_wac_reference"] for f in fx if "vs_wac_reference" in f]

    def med(xs):
        return float(np.median(xs)) if xs else None

    return {"n": len(rows), "fixed": len(fx),
            "fix_rate_ci95": rate_ci(len(fx), len(rows))["ci95"],
            "median_vs_wac_km": med([x["err_km"] for x in w]),
            "max_vs_wac_km": max([x["err_km"] for x in w]) if w else None,
            "median_vs_wac_deg": med([x["att_deg"] for x in w]),
            "median_vs_wac_mahalanobis": med([x["mahalanobis"] for x in w]),
            "median_vs_spice_km": med([f["err_km"] for f in fx]),
            "within_target": sum(x["err_km"] <= 1.0 and x["att_deg"] <= 0.1 for x in w),
            "no_fix": sorted({_reason_key(r[variant].get("reason", ""))
                              for r in rows if r[variant].get("status") != "fixed"})}


def apollo_summary(rows) -> dict:
    """Per variant of :func:`suite_apollo`: trials, fixes, and the errors of the fixes against
    the WAC reference and SPICE (medians, worst), overall and per frame; ``within_target``
    counts fixes within 1 km and 0.1 deg of the WAC reference (issue 6's target, applied to
    the independent reference)."""
    if not rows:
        return {}
    variants = [k for k, v in rows[0].items() if isinstance(v, dict) and "status" in v]
    frames = sorted({r["image_id"] for r in rows})
    return {v: {**_apollo_stats(rows, v),
                "frames": {iid: _apollo_stats([r for r in rows if r["image_id"] == iid], v)
                           for iid in frames}}
            for v in variants}


# resect settings compared on the rendered suites (docs/resect.md, "Catalogue and detection
# error model"): the stage as it was (version 2: nuisances 8 px / 1 km, the old noise model, no
# rim-centre correction, no data snooping), the default (version 3, real-catalogue errors), and
# the default with the simulator layer configs/simulator.yaml (the catalogue is exact there)
V2_MODEL = {"bias_sigma_px": 8.0, "height_sigma_km": 1.0, "sigma_px": 1.0, "sigma_rel": 0.0,
            "cat_sigma_xy_rel": 0.01, "cat_rim_height_rel": 0.0, "cat_sigma_h_rel": 0.05,
            "cat_sigma_h_max_km": 1.5, "rim_centre_correction": False, "snoop_alpha": 0.0,
            "readmit_alpha": 0.0}


def _simulator_layer() -> dict:
    import yaml

    return yaml.safe_load((REPO / "configs" / "simulator.yaml").read_text())["resect"]


SIMULATOR_MODEL = _simulator_layer()
SIM_VARIANTS = {
    "v2": V2_MODEL,
    "default": {},
    "simulator": SIMULATOR_MODEL,
    "simulator_uncapped": {**SIMULATOR_MODEL, "max_position_sigma_gsd": 1000.0},
    # the OpenCV baseline of the resection's RANSAC (USAC MAGSAC++), side by side
    "simulator_opencv": {**SIMULATOR_MODEL, "method": "opencv-usac_magsac"},
}


D_BINS_KM = ((3, 5), (5, 8), (8, 12), (12, 20), (20, 30), (30, 50), (50, 80), (80, 200))


def _rendered_summary(rr) -> dict:
    """Fixes, wrong fixes (with their intervals), median errors, NEES and the no-fix reasons
    of one setting's rows over rendered images."""
    fixed = [r for r in rr if r["status"] == "fixed"]
    n_wrong = sum(r["wrong"] for r in fixed)
    reasons: dict[str, int] = {}
    for r in rr:
        if r["status"] != "fixed":
            key = ":".join(_reason_key(r["reason"]).split(":")[0:2])[:60]
            reasons[key] = reasons.get(key, 0) + 1
    return {
        "n_images": len(rr), "fixed": len(fixed),
        "fix_rate_ci95": rate_ci(len(fixed), len(rr))["ci95"],
        "wrong_fixes": n_wrong, "wrong_fix_rate_upper95": rate_ci(n_wrong, len(rr))["upper95"],
        "median_err_gsd": float(np.median([r["err_gsd"] for r in fixed])) if fixed else None,
        "median_att_deg": float(np.median([r["att_deg"] for r in fixed])) if fixed else None,
        "mean_nees": float(np.mean([r["mahalanobis"] ** 2 for r in fixed])) if fixed else None,
        "no_fix": dict(sorted(reasons.items(), key=lambda kv: -kv[1]))}


def draw_prior(R, C, rng, *, position_km: float, attitude_deg: float = 1.0,
               lost: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """A prior drawn around a true pose: ``(C_prior, R_prior, attitude_sigma_deg)``.

    Tracking: ``position_km`` off in a random 3-D direction and ``attitude_deg`` about a
    random axis. ``lost``: ``position_km`` off along the surface in a random direction, the
    attitude unknown (a uniformly random rotation, sigma 180 deg).
    """
    from scipy.spatial.transform import Rotation

    d = rng.normal(size=3)
    if lost:
        up = C / np.linalg.norm(C)
        d -= (d @ up) * up
        return (C + position_km * d / np.linalg.norm(d),
                Rotation.random(random_state=rng).as_matrix(), 180.0)
    ax = rng.normal(size=3)
    Rp = Rotation.from_rotvec(np.radians(attitude_deg) * ax / np.linalg.norm(ax)).as_matrix() @ R
    return C + position_km * d / np.linalg.norm(d), Rp, attitude_deg


LOST_VARIANTS = {"default": {}, "simulator": SIMULATOR_MODEL,
                 "simulator_uncapped": {**SIMULATOR_MODEL, "max_position_sigma_gsd": 1000.0}}


def suite_simulated_lost(name: str, n: int, seed: int, cache: Path, *, position_km=100.0):
    """Rendered images lost in space: the whole pipeline from a prior ``position_km`` off
    along the surface (that sigma) with the attitude unknown (a random rotation, sigma 180
    deg), on the first ``n`` renders of suite ``name`` already in ``cache/img`` (the
    ``simulated_*`` suites render them); resect under ``LOST_VARIANTS``; error against the
    simulator's truth."""
    from pipeline.cli.main import main as cli_main

    img = Path(cache) / "img"
    pngs = sorted(img.glob(f"{name}-{seed}-*.png"))[:n]
    root = Path(tempfile.mkdtemp(prefix="bench_fix_lost_"))
    rows = {k: [] for k in LOST_VARIANTS}
    try:
        for k, png in enumerate(pngs):
            iid = png.stem
            truth = json.loads((img / f"{iid}.truth.json").read_text())
            R, C = np.array(truth["cam_from_world_rotation"]), np.array(truth["position_km"])
            gsd = truth["gsd_km"]["centre"]
            Cp, Rp, att_sigma = draw_prior(R, C, np.random.default_rng([seed, k, 2]),
                                           position_km=position_km, lost=True)
            meta = json.loads((img / f"{iid}.json").read_text())
            meta["prior"].update(position_km=Cp.tolist(), cam_from_world_rotation=Rp.tolist(),
                                 position_sigma_km=position_km, attitude_sigma_deg=att_sigma)
            mp = root / f"{iid}.json"
            mp.write_text(json.dumps(meta))
            t0 = time.perf_counter()
            cli_main(["run", str(png), "--meta", str(mp), "--out", str(root / "out"), "--to",
                      "identify", "--no-report", "--quiet"])
            t_id = time.perf_counter() - t0
            idf = _latest_file(root / "out" / iid, "03_identify", "identify.json")
            idj = json.loads(idf.read_text()) if idf else {"reason": "not run"}
            dtf = _latest_file(root / "out" / iid, "02_detect", "detect.json")
            dj = json.loads(dtf.read_text()) if dtf else {}
            for vname, ov in LOST_VARIANTS.items():
                row = {"image_id": iid, "gsd_m": gsd * 1000, "time_s_to_identify": t_id,
                       "sun_azimuth_source": dj.get("sun_azimuth_source"),
                       "n_detected": dj.get("n_detected"), "mode": idj.get("mode")}
                if idj.get("status") != "ok":
                    row.update(status="no_fix",
                               reason="identify: " + str(idj.get("reason", ""))[:100])
                else:
                    fix = resect_direct(root / "out" / iid, png, mp, root / "resect" / vname / iid,
                                        **ov)
                    row.update(status=fix["status"], reason=fix.get("reason", "")[:120],
                               n_inliers=fix.get("n_inliers"))
                    if fix["status"] == "fixed":
                        row.update(_score_fix(fix, R, C, gsd))
                rows[vname].append(row)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    out = {"suite": name, "n": len(pngs), "seed": seed, "position_km": position_km}
    for vname, rr in rows.items():
        out[vname] = {
            **_rendered_summary(rr),
            "identified": sum(r.get("n_inliers") is not None for r in rr),
            "median_time_s_to_identify": float(np.median([r["time_s_to_identify"] for r in rr]))
            if rr else None,
            "rows": rr}
    return out


def simulator_error_model(truth_files, *, rim_rel: float = 0.03, rim_max_km: float = 1.5,
                          runs: Path | None = None) -> dict:
    """The catalogue-centre error of the simulator's truth, measured per diameter bin.

    For each visible catalogue crater of each ``*.truth.json`` (pinhole cameras): the height
    of its rendered rim plane (the radial point projecting to the truth's ``u_px, v_px``)
    minus the catalogue's ``h_km`` (``dh``), then that minus the mean model
    ``min(rim_rel D, rim_max_km)``; and the truth rim-ellipse centre minus the predicted one
    (projected centre + :func:`pipeline.resect.resection.rim_centre_offset_px`), in km on the ground
    per axis. With ``runs`` (the runs of those images): detected minus truth ellipse centre
    of identify's inliers, per detected diameter bin (the detection noise)."""
    import csv

    from pipeline.io.stagefiles import read_craters, read_matches
    from pipeline.resect.resection import rim_centre_offset_px

    cat = load_catalogue(REPO / "data" / "catalogue" / "unified.parquet")
    where = {c: k for k, c in enumerate(cat.column("id"))}
    h_cat = np.asarray(cat.column("h_km"), float)
    rec = []
    det = []
    for tj in truth_files:
        t = json.loads(Path(tj).read_text())
        cam = t.get("camera", {})
        if "cam_from_world_rotation" not in t or cam.get("model") != "pinhole":
            continue
        Kt = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
        R = np.array(t["cam_from_world_rotation"])
        tt = -R @ np.array(t["position_km"])
        with open(str(tj).replace(".truth.json", ".truth_craters.csv"), newline="") as fh:
            rows = [r for r in csv.DictReader(fh)
                    if r["visible"] == "True" and r["catalogue_id"] in where]
        for r in rows:
            k = where[r["catalogue_id"]]
            up = cat.xyz_km[k] / np.linalg.norm(cat.xyz_km[k])
            (p0, p1), (z0, _) = project_points(
                Kt, R, tt, up * (R_MOON_KM + h_cat[k] + np.array([[0.0], [1.0]])))
            g = p1 - p0
            if g @ g < 0.25:  # < 0.5 px per km: the height is not seen there
                continue
            uv = np.array([float(r["u_px"]), float(r["v_px"])])
            dh = float((uv - p0) @ g / (g @ g))
            X = up * (R_MOON_KM + h_cat[k] + dh)
            D = float(r["diameter_km"])
            pred = uv + rim_centre_offset_px(X[None], [D], Kt, R, tt)[0]
            ell = np.array([float(r["ellipse_u_px"]), float(r["ellipse_v_px"])])
            rec.append((D, dh, *((ell - pred) * z0 / Kt[0, 0])))
        if runs is not None:
            iid = Path(tj).name.split(".")[0]
            m = _latest_file(runs / iid, "03_identify", "matches.csv")
            c = _latest_file(runs / iid, "02_detect", "craters.csv")
            if m is None or c is None:
                continue
            mrow, mid, minl = read_matches(m)
            uvd, _ = read_craters(c)
            truth = {r["catalogue_id"]: r for r in rows}
            for j in range(len(mrow)):
                if minl[j] and mid[j] in truth:
                    tr = truth[mid[j]]
                    det.append((float(tr["diameter_px"]),
                                *(uvd[mrow[j]] - [float(tr["ellipse_u_px"]),
                                                  float(tr["ellipse_v_px"])])))
    a = np.array(rec).reshape(-1, 4)
    out = {"n_images": len(truth_files), "n_craters": len(a), "rim_rel": rim_rel,
           "rim_max_km": rim_max_km, "bins": []}
    for lo, hi in D_BINS_KM:
        m = (a[:, 0] >= lo) & (a[:, 0] < hi)
        if m.sum() < 5:
            continue
        dh = a[m, 1]
        res = dh - np.minimum(rim_rel * a[m, 0], rim_max_km)
        out["bins"].append({
            "d_km": [lo, hi], "n": int(m.sum()), "dh_mean_km": float(dh.mean()),
            "dh_median_km": float(np.median(dh)), "dh_rms_km": float(np.sqrt(np.mean(dh**2))),
            "resid_sd_km": float(res.std()), "resid_mean_km": float(res.mean()),
            "xy_rms_km": float(np.sqrt(np.mean(a[m, 2:] ** 2)))})
    if det:
        d = np.array(det)
        out["detection"] = []
        for lo, hi in ((0, 15), (15, 30), (30, 60), (60, 120), (120, 5000)):
            m = (d[:, 0] >= lo) & (d[:, 0] < hi)
            if m.sum() >= 3:
                out["detection"].append({
                    "d_px": [lo, hi], "n": int(m.sum()),
                    "mean_px": d[m, 1:].mean(axis=0).tolist(),
                    "rms_per_axis_px": float(np.sqrt(np.mean(d[m, 1:] ** 2)))})
    return out


def suite_simulated(names, n: int, seed: int, cache: Path | None = None) -> dict:
    """Rendered images through detect and identify, then resect alone under each of
    ``SIM_VARIANTS``; error against the simulator's truth.

    ``cache``: a folder that keeps the renders (``img/``) and the runs (``out/``) between calls
    (rendering costs ~5 s per image); without it a temporary folder is used."""
    from pipeline.cli.main import main as cli_main
    from pipeline.simulate.simulate import suite_is_current

    root = Path(cache) if cache else Path(tempfile.mkdtemp(prefix="bench_fix_sim_"))
    rows = {k: [] for k in SIM_VARIANTS}
    try:
        for name in names:
            img = root / "img"
            pngs = sorted(img.glob(f"{name}-{seed}-*.png"))[:n]
            # (several suites share img/: each keeps a copy of its index, with the simulator's
            # fingerprint, to tell renders of an older simulator)
            stamp = img / f"{name}-{seed}.index.json"
            if len(pngs) < n or not suite_is_current(stamp, n=n):
                cli_main(["simulate", "suite", name, "--n", str(n), "--seed", str(seed),
                          "--out", str(img)])
                shutil.copyfile(img / "index.json", stamp)
                pngs = sorted(img.glob(f"{name}-{seed}-*.png"))[:n]
            for png in pngs:
                iid = png.stem
                cli_main(["run", str(png), "--out", str(root / "out"), "--to", "identify",
                          "--no-report", "--quiet"])
                truth = json.loads((img / f"{iid}.truth.json").read_text())
                gsd = truth["gsd_km"]["centre"]
                R = np.array(truth["cam_from_world_rotation"])
                C = np.array(truth["position_km"])
                idf = _latest_file(root / "out" / iid, "03_identify", "identify.json")
                idj = json.loads(idf.read_text()) if idf else {"reason": "not run"}
                # the identify stage's own time (its manifest; the run that computed it)
                man = _latest_file(root / "out" / iid, "03_identify", "manifest.json")
                t_id = json.loads(man.read_text()).get("elapsed_s") if man else None
                for vname, ov in SIM_VARIANTS.items():
                    row = {"image_id": iid, "gsd_m": gsd * 1000,
                           "n_truth_craters": len(truth.get("craters", [])),
                           "identify_stage_s": t_id}
                    if idj.get("status") != "ok":
                        row.update(status="no_fix", reason="identify: "
                                   + str(idj.get("reason", ""))[:100])
                    else:
                        fix = resect_direct(root / "out" / iid, png, img / f"{iid}.json",
                                            root / "resect" / vname / iid, **ov)
                        ig = fix.get("integrity", {}).get("position_sigma", {})
                        row.update(status=fix["status"], reason=fix.get("reason", "")[:120],
                                   n_inliers=fix.get("n_inliers"), time_s=fix.get("time_s"),
                                   sigma_gsd=(ig["value"] / fix["gsd_nadir_km"]
                                              if ig.get("value") else None))
                        if fix["status"] == "fixed":
                            row.update(_score_fix(fix, R, C, gsd))
                    rows[vname].append(row)
        model = simulator_error_model(
            sorted(p for name in names
                   for p in (root / "img").glob(f"{name}-{seed}-*.truth.json"))[: n * len(names)],
            runs=root / "out")
    finally:
        if cache is None:
            shutil.rmtree(root, ignore_errors=True)
    out = {"suites": list(names), "n_per_suite": n, "seed": seed, "error_model": model,
           "variants": {k: {kk: vv for kk, vv in v.items()} for k, v in SIM_VARIANTS.items()}}
    for vname, rr in rows.items():
        fixed = [r for r in rr if r["status"] == "fixed"]
        res_ = [r for r in rr if r.get("n_inliers")]
        out[vname] = {
            **_rendered_summary(rr),
            "n_resected": len(res_),
            "fix_rate": len(fixed) / len(rr) if rr else 0.0,
            "median_err_over_crlb": (float(np.median([r["err_over_crlb"] for r in fixed
                                                      if r.get("err_over_crlb")]))
                                     if fixed else None),
            "median_sigma_gsd": float(np.median([r["sigma_gsd"] for r in res_
                                                 if r["sigma_gsd"]])) if res_ else None,
            **_time_stats([r["identify_stage_s"] for r in rr], "identify_stage_s"),
            "median_resect_time_s": (float(np.median([r["time_s"] for r in res_
                                                      if r.get("time_s") is not None]))
                                     if any(r.get("time_s") is not None for r in res_)
                                     else None),
            "rows": rr}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "fix.json"))
    ap.add_argument("--quick", action="store_true", help="small suites (< 60 s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sim-cache", default="",
                    help="keep the rendered images and their runs in this folder")
    ap.add_argument("--n-sim", type=int, default=0,
                    help="rendered images per suite (default 16; --quick: 1)")
    ap.add_argument("--n-trn", type=int, default=100, help="rendered trn images")
    ap.add_argument("--n-trn-dense", type=int, default=60, help="rendered trn_dense images")
    ap.add_argument("--n-trn-lost", type=int, default=30,
                    help="trn renders run lost in space (100 km, attitude unknown)")
    ap.add_argument("--no-apollo", action="store_true", help="skip the real-frame suite")
    ap.add_argument("--apollo-draws", type=int, default=5,
                    help="priors drawn per real frame (10 km / 1 deg off SPICE)")
    ap.add_argument("--n-heldout", type=int, default=1000,
                    help="tracking views (>= 15 seen) of the held-out sample (--quick: 30)")
    ap.add_argument("--apollo-lost-draws", type=int, default=3,
                    help="lost-in-space priors per real frame (100 km off, attitude unknown)")
    args = ap.parse_args(argv)
    n_track, n_lost, n_sim = (30, 8, 1) if args.quick else (200, 100, 16)
    n_sim = args.n_sim or n_sim
    cat = load_catalogue(REPO / "data" / "catalogue" / "unified.parquet")
    xyz = cat.xyz_km
    dkm = np.asarray(cat.column("diameter_km"), float)
    t0 = time.perf_counter()
    res = {"quick": args.quick, "seed": args.seed, "catalogue_rows": len(cat)}
    tr, info = suite_tracking(xyz, dkm, n_track, args.seed)
    res["tracking"] = {m: _summary(r) for m, r in tr.items()}
    p, o = res["tracking"]["pycolmap"], res["tracking"]["opencv-usac_magsac"]
    res["tracking"]["ratio_pycolmap_over_opencv"] = {
        k: (p[k] / o[k] if p[k] and o[k] else None)
        for k in ("median_err_m", "median_time_s", "fix_rate")}
    tr15, info15 = suite_tracking(xyz, dkm, n_track, args.seed + 10, methods=("pycolmap",),
                                  min_seen=15)
    res["tracking_15plus"] = {**_summary(tr15["pycolmap"]), **info15}
    res["tracking_15plus_noise"] = {}
    # the same views, other detection noise, configured right; and 2 px configured as 1 px
    for noise, conf in [(s, None) for s in NOISE_SWEEP_PX] + [(2.0, 1.0)]:
        trn_, info_ = suite_tracking(xyz, dkm, n_track, args.seed + 10, methods=("pycolmap",),
                                     min_seen=15, noise_px=noise, configured_px=conf)
        key = f"{noise:g}px" + ("" if conf is None else f"_configured_{conf:g}px")
        res["tracking_15plus_noise"][key] = {**_summary(trn_["pycolmap"]), **info_}
    trh, infoh = suite_tracking(xyz, dkm, 30 if args.quick else args.n_heldout,
                                args.seed + 20, methods=("pycolmap",), min_seen=15)
    res["tracking_15plus_heldout"] = {**_summary(trh["pycolmap"]), **infoh}
    lost_rows, lost_info, index = suite_lost(xyz, dkm, n_lost, args.seed + 1)
    res["lost"] = {**_summary(lost_rows), **lost_info}
    lost15, lost15_info, _ = suite_lost(xyz, dkm, n_track if not args.quick else n_lost,
                                        args.seed + 11, index=index, min_seen=15)
    res["lost_15plus"] = {**_summary(lost15), **lost15_info}
    # the renders and runs of the rendered suites (a temporary folder without --sim-cache,
    # removed at the end; the lost-in-space suite reuses the trn renders)
    cache = Path(args.sim_cache) if args.sim_cache else Path(tempfile.mkdtemp(prefix="bench_fix_"))
    # rendered suites: highlands + maria (GSD 50-400 m, few catalogue craters in many frames)
    # and the navigation suites trn (150-400 m, |lat| <= 55) and trn_dense (60-150 m over the
    # D >= 1 km Wang tile) of configs/suites.yaml
    n_trn, n_dense = (2, 1) if args.quick else (args.n_trn, args.n_trn_dense)
    for key, names, n in (("simulated", ("highlands", "maria"), n_sim),
                          ("simulated_trn", ("trn",), n_trn),
                          ("simulated_trn_dense", ("trn_dense",), n_dense)):
        try:
            res[key] = suite_simulated(names, n, args.seed, cache)
        except Exception as exc:  # noqa: BLE001 - needs the simulator and the detect stage
            res[key] = {"error": f"{type(exc).__name__}: {exc}"}
    try:  # (on the trn renders of the simulated_trn suite)
        res["simulated_trn_lost"] = suite_simulated_lost(
            "trn", min(n_trn, args.n_trn_lost), args.seed, cache)
    except Exception as exc:  # noqa: BLE001 - needs the rendered suite and every stage
        res["simulated_trn_lost"] = {"error": f"{type(exc).__name__}: {exc}"}
    if not args.sim_cache:
        shutil.rmtree(cache, ignore_errors=True)
    if not args.no_apollo:
        try:
            res["apollo"] = suite_apollo(seed=args.seed,
                                         n_draws=1 if args.quick else args.apollo_draws)
            res["apollo_summary"] = apollo_summary(res["apollo"])
            res["apollo_lost"] = suite_apollo(position_km=100.0, seed=args.seed, lost=True,
                                              n_draws=1 if args.quick else args.apollo_lost_draws)
            res["apollo_lost_summary"] = apollo_summary(res["apollo_lost"])
        except Exception as exc:  # noqa: BLE001 - the real suite needs the other stages
            res["apollo"] = {"error": f"{type(exc).__name__}: {exc}"}
    res["elapsed_s"] = time.perf_counter() - t0
    res["rows"] = {"tracking": tr, "tracking_15plus": tr15,
                   "tracking_15plus_heldout": trh["pycolmap"], "lost": lost_rows,
                   "lost_15plus": lost15}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=float))
    show = {k: v for k, v in res.items() if k != "rows"}
    for key in ("simulated", "simulated_trn", "simulated_trn_dense", "simulated_trn_lost"):
        if isinstance(show.get(key), dict):
            show[key] = {k: ({kk: vv for kk, vv in v.items() if kk != "rows"}
                             if isinstance(v, dict) else v) for k, v in show[key].items()}
    print(json.dumps(show, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
