"""Stage ``resect``: the camera pose from the identified craters, its covariance and Cramer-Rao
bound, the integrity checks, and ``fix.json`` (schema ``selenofix.fix/1``).

Reads ``craters.csv`` (detect), ``matches.csv`` (identify), the catalogue and the sidecar;
estimates the pose with a robust resection on the matches (pycolmap by default), and writes
``fix.json`` with ``status: fixed`` only when every integrity check passes, else
``status: no_fix`` with the failed checks as the reason (no position claimed). See
``docs/resect.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar, Literal

import numpy as np

from pipeline.catalogue.catalogue import load_catalogue
from pipeline.core.chisquare import chi2_isf
from pipeline.core.config import plain_config
from pipeline.geometry.camera import Pose, project_world
from pipeline.geometry.selenography import R_MOON_KM, xyz_to_latlon, xyz_to_seed
from pipeline.io.asp_camera import NotRepresentable, asp_pinhole_text
from pipeline.io.atomic import atomic_write
from pipeline.io.stagefiles import FIX_SCHEMA, read_matches, write_fix, write_residuals
from pipeline.resect.noise import sigma_model
from pipeline.resect.resection import (
    bias_check,
    crlb_pose,
    estimate_pose,
    integrity_checks,
    point_covariance_px,
    refine_pose_weighted,
    refine_pose_with_bias,
    reprojection_residuals,
    rim_centre_offset_px,
    rotation_angle_deg,
    whitened_system,
)
from pipeline.run.stage import Outcome, Stage, StageContext
from stages._fix_inputs import camera_of, detections_of, intrinsics_of, require_prior

_CHECK_TEXT = {
    "inliers": "{v:.0f} inliers, fewer than {t:.0f}",
    "spread": "inliers cover {v:.3g} of the image, less than {t:.3g}",
    "residuals_chi2": "residuals too large for the noise model (p = {v:.2g} < {t:.2g})",
    "prior_position": "position disagrees with the prior (p = {v:.2g} < {t:.2g})",
    "prior_attitude": "attitude disagrees with the prior (p = {v:.2g} < {t:.2g})",
    "position_sigma": "position sigma {v:.3g} km over the limit {t:.3g} km",
    "conditioning": "ill-conditioned geometry (condition {v:.3g} > {t:.3g})",
    "bias": "common image shift beyond its prior (p = {v:.2g} < {t:.2g})",
}


def rim_plane_points(X, D_km, cfg: ResectConfig) -> np.ndarray:
    """Catalogue centres raised to the rim plane the detected ellipse belongs to
    (``cat_rim_height_rel`` x D, at most ``cat_rim_height_max_km``), ME km, shape (N, 3)."""
    X = np.asarray(X, float)
    rim_h = np.minimum(cfg.cat_rim_height_rel * np.asarray(D_km, float), cfg.cat_rim_height_max_km)
    return X + rim_h[:, None] * X / np.linalg.norm(X, axis=1, keepdims=True)


def catalogue_sigmas(D_km, cfg: ResectConfig) -> tuple[np.ndarray, np.ndarray]:
    """The catalogue error model: horizontal (per axis) and height sigma of each crater's
    position, km, shapes (N,), from its diameter and the ``cat_sigma_*`` settings."""
    D_km = np.asarray(D_km, float)
    s_xy = np.hypot(cfg.cat_sigma_km, cfg.cat_sigma_xy_rel * D_km)
    s_h = np.hypot(cfg.cat_sigma_h_floor_km,
                   np.minimum(cfg.cat_sigma_h_rel * D_km, cfg.cat_sigma_h_max_km))
    return s_xy, s_h


def detection_sigmas(diameter_px, uv_raw, cfg: ResectConfig, *, width: float,
                     height: float) -> np.ndarray:
    """The detection noise model of the config, per coordinate, px, shape (N,):
    :func:`stages._fix_inputs.sigma_model` with its ``sigma_*`` settings and the border
    term (``uv_raw``: detected centres, raw pixels, shape (N, 2))."""
    return sigma_model(diameter_px, sigma_px=cfg.sigma_px, sigma_rel=cfg.sigma_rel,
                       uv_px=uv_raw, width=width, height=height,
                       border_rel=cfg.sigma_border_rel, border_radii=cfg.sigma_border_radii)


def reassociation_candidates(det_uv, det_d_px, cat_xyz, cat_d_km, K, est, cfg: ResectConfig,
                             *, width: int, height: int, matched_det, matched_cat,
                             rim_centre: bool) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of a detection and a catalogue crater, neither of them matched yet, at a pose.

    :func:`pipeline.identify.identification.guided_matching` at the pose ``est`` (one-to-one, nearest
    first) with identify's gate, ``hypot(max_error_px, 4 cat_sigma_xy_rel D)``, and a size
    gate of ``reassociate_size_log``; the pairs whose detection or crater is already matched
    are left out. The caller admits them by the noise model's chi2 test.

    Parameters
    ----------
    det_uv : (D, 2) ideal px; det_d_px : (D,)
    cat_xyz : (N, 3) km (catalogue centres); cat_d_km : (N,)
    K : (3, 3); est : PoseEstimate
    matched_det, matched_cat : int arrays
        Detection rows and catalogue rows already matched.

    Returns
    -------
    det_rows, cat_rows : ndarray (P,) int
    """
    from pipeline.identify.identification import guided_matching

    C = -np.asarray(est.R).T @ np.asarray(est.t)
    pairs = guided_matching(det_uv, det_d_px, rim_plane_points(cat_xyz, cat_d_km, cfg),
                            cat_d_km, K, est.R, C, width=width, height=height,
                            max_error_px=cfg.max_error_px,
                            size_log_gate=cfg.reassociate_size_log,
                            error_rel=4.0 * cfg.cat_sigma_xy_rel, rim_centre=rim_centre)
    if len(pairs) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    new = ~np.isin(pairs[:, 0], matched_det) & ~np.isin(pairs[:, 1], matched_cat)
    return pairs[new, 0], pairs[new, 1]


def _mahalanobis2(uv, X, up_unit, cov_px, K, est, *, height_km: float, bias) -> np.ndarray:
    """Squared Mahalanobis distance of each match's residual under its 2x2 covariance, (N,):
    centres ``uv`` (N, 2, rim-centre corrected) against ``X`` (N, 3) raised by ``height_km``
    along ``up_unit``, at the pose ``est``, less the common image ``bias`` (2,)."""
    r = reprojection_residuals(uv, X + height_km * up_unit, K, est.R, est.t) - bias
    return np.einsum("ni,nij,nj->n", r, np.linalg.inv(cov_px), r)


def _describe(check) -> str:
    """One readable phrase for a failed integrity check (its name, value and threshold)."""
    text = _CHECK_TEXT.get(check.name, check.name + " {v:.4g} vs {t:.4g}")
    return f"{check.name}: {text.format(v=check.value, t=check.threshold)}"


@dataclass(frozen=True)
class ResectConfig:
    """Options of the resect stage (config section ``resect``)."""

    method: Literal["pycolmap", "opencv-usac_magsac", "opencv-usac_default",
                    "opencv-ransac"] = "pycolmap"  # the OpenCV ones: the baseline
    sigma_px: float = 0.55            # detection centre noise floor per coordinate, px
    sigma_rel: float = 0.011          # ... plus this fraction of the detected diameter
    sigma_border_rel: float = 0.17    # ... times 1 + this x max(0, radii - m)^2, m the centre's
    sigma_border_radii: float = 3.0   # distance from the image border in detected radii
    cat_sigma_xy_rel: float = 0.03    # catalogue centre error along the surface, x diameter
    #                                   (real catalogues, three-cornered hat: resect.md)
    cat_sigma_h_rel: float = 0.035    # catalogue centre height error (floor/rim), x diameter
    cat_sigma_h_max_km: float = 1.1   # ... at most this, km (crater depths saturate)
    cat_sigma_km: float = 0.05        # floor of the catalogue's horizontal error, km
    cat_sigma_h_floor_km: float = 0.2   # floor of its height error (the terrain under a
    #                                   small crater that the DEM smooths), km
    cat_rim_height_rel: float = 0.03  # the matched point is raised by this x D above the
    #                                   catalogue's centre height (the rim plane of the ellipse)
    cat_rim_height_max_km: float = 1.5  # ... at most this, km
    rim_centre_correction: bool = True  # remove the rim-ellipse centre offset (projection)
    snoop_alpha: float = 1e-3         # data snooping: drop the worst inlier below this p-value
    readmit_alpha: float = 1e-3       # matches outside RANSAC's threshold whose residual passes
    #                                   the chi2 test at this p-value join the inliers (0: off)
    reassociate: bool = True          # at the refined pose, detections that identify left
    #                                   unmatched are paired with unmatched catalogue craters
    #                                   and admitted by the same test (needs readmit_alpha > 0)
    reassociate_size_log: float = 0.7  # ... when their diameters agree within this (log)
    weighted: bool = True             # weighted ML refinement under that noise model
    bias_sigma_px: float = 0.0        # prior sigma of a common image-plane bias (nuisance), px;
    #                                   0: none (see docs/resect.md, "Systematic errors")
    height_sigma_km: float = 0.0      # prior sigma of a common height of the matched centres, km
    bias_alpha: float = 1e-4          # the estimated common bias must be consistent with it
    max_error_px: float = 4.0         # RANSAC inlier threshold, px
    min_inliers: int = 8
    min_hull_fraction: float = 0.05   # inliers' convex hull / image area
    chi2_alpha: float = 1e-4          # residual test p-value threshold
    prior_alpha: float = 1e-4         # prior agreement p-value threshold
    max_position_sigma_km: float = 5.0
    max_position_sigma_gsd: float = 2.0  # ... and at most this many nadir GSDs (alt / f)
    max_condition: float = 1e10
    seed_unit_radius_km: float = 1738.1
    seed: int = 0

    #: the interval each number must lie in (pipeline.core.config: checked when loaded)
    RANGES: ClassVar[dict[str, str]] = {
        "sigma_px": "(0, inf)", "sigma_rel": "[0, inf)", "sigma_border_rel": "[0, inf)",
        "sigma_border_radii": "[0, inf)", "cat_sigma_xy_rel": "[0, inf)",
        "cat_sigma_h_rel": "[0, inf)", "cat_sigma_h_max_km": "[0, inf)",
        "cat_sigma_km": "[0, inf)", "cat_sigma_h_floor_km": "[0, inf)",
        "cat_rim_height_rel": "[0, inf)", "cat_rim_height_max_km": "[0, inf)",
        "snoop_alpha": "[0, 1)", "readmit_alpha": "[0, 1)", "reassociate_size_log": "(0, inf)",
        "bias_sigma_px": "[0, inf)", "height_sigma_km": "[0, inf)", "bias_alpha": "(0, 1)",
        "max_error_px": "(0, inf)", "min_inliers": "[3, inf)", "min_hull_fraction": "[0, 1]",
        "chi2_alpha": "[0, 1)", "prior_alpha": "[0, 1)", "max_position_sigma_km": "(0, inf]",
        "max_position_sigma_gsd": "(0, inf]", "max_condition": "(0, inf]",
        "seed_unit_radius_km": "(0, inf)", "seed": "[0, inf)"}


def _m(a) -> list:
    return np.asarray(a, float).round(12).tolist()


class Resect(Stage):
    """Robust resection, covariance, CRLB and integrity: the fix."""

    name = "resect"
    version = 7  # 7: camera.tsai (the fixed camera for ASP); 6: re-association at the
    #              refined pose; 5: detection noise grows near the image border; 4: re-admission
    needs = ("detect", "identify")
    Config = ResectConfig
    uses = ("meta", "catalogue")

    def run(self, ctx: StageContext) -> Outcome | None:
        cfg: ResectConfig = ctx.config
        camera = camera_of(ctx)
        K = intrinsics_of(camera)
        W, H = int(camera.width), int(camera.height)
        det = detections_of(ctx, camera, K)
        prior = require_prior(ctx)
        rows, cat_ids, _ = read_matches(ctx.inputs["identify"] / "matches.csv")
        fix = {"schema": FIX_SCHEMA, "image_id": ctx.image_id, "frame": "MOON_ME",
               "n_detected": len(det), "n_candidates": int(len(rows)), "n_inliers": 0,
               "method": cfg.method}
        if len(rows) < cfg.min_inliers:
            return self._no_fix(ctx, fix, f"only {len(rows)} matches from identify")
        cat = load_catalogue(ctx.resources["catalogue"])
        cat_rows = cat.rows_of_ids(cat_ids)
        missing = cat_ids[cat_rows < 0]
        if len(missing):
            return self._no_fix(ctx, fix, f"{len(missing)} matched ids not in the catalogue "
                                          f"(e.g. {missing[0]!r})")
        cat_D_all = np.asarray(cat.column("diameter_km"), float)
        X = cat.xyz_km[cat_rows]
        D_km = cat_D_all[cat_rows]
        X = rim_plane_points(X, D_km, cfg)
        use_cc = cfg.rim_centre_correction
        uv_det = det.uv[rows]
        sig = detection_sigmas(det.diameter_px[rows], det.uv_raw[rows], cfg, width=W, height=H)
        ransac = {"method": cfg.method, "width": W, "height": H, "max_error_px": cfg.max_error_px,
                  "min_inliers": cfg.min_inliers, "seed": cfg.seed}
        est = estimate_pose(uv_det, X, K, **ransac)
        if not est:
            return self._no_fix(ctx, fix, f"resection failed: {est.reason}")
        off = np.zeros_like(uv_det)
        if use_cc:  # detections are rim-ellipse centres: RANSAC again with the offsets removed
            off = rim_centre_offset_px(X, D_km, K, est.R, est.t)
            est2 = estimate_pose(uv_det - off, X, K, **ransac)
            if est2:
                est = est2
                off = rim_centre_offset_px(X, D_km, K, est.R, est.t)
            else:
                off[:] = 0.0
        uv = uv_det - off
        s_xy, s_h = catalogue_sigmas(D_km, cfg)
        cov_px = point_covariance_px(X, K, est.R, est.t, sigma_px=sig, sigma_xy_km=s_xy,
                                     sigma_h_km=s_h)
        inl = est.inliers
        n_in = int(inl.sum())
        nuis_on = cfg.weighted and (cfg.bias_sigma_px > 0 or cfg.height_sigma_km > 0)
        bias = np.zeros(2)
        cov_b = None
        height_km = height_sig = 0.0
        # data snooping: the worst inlier beyond the chi2 (2 dof) quantile of ``snoop_alpha``
        # under the noise model is dropped and the pose refined again (RANSAC's 4 px threshold
        # admits 5-sigma points when the noise is 0.6 px); at most a tenth of the inliers
        snoop = cfg.snoop_alpha if cfg.weighted else 0.0
        n_snooped, max_snoop = 0, max(1, n_in // 10)
        readmit = cfg.readmit_alpha if cfg.weighted else 0.0
        n_readmitted = n_readmit_rounds = 0
        reassoc = cfg.reassociate and readmit > 0
        n_reassociated = n_reassoc_rounds = 0
        up_unit = X / np.linalg.norm(X, axis=1, keepdims=True)
        while True:
            n_in = int(inl.sum())
            for _ in range(2 if (cfg.weighted and use_cc) else 1):
                if nuis_on:  # 0 for both priors: the plain weighted model
                    R1, t1, nuis, cov9, chi2 = refine_pose_with_bias(
                        uv[inl], X[inl], K, est.R, est.t, cov_px[inl],
                        bias_sigma_px=cfg.bias_sigma_px, height_sigma_km=cfg.height_sigma_km)
                    factor = max(1.0, chi2 / max(2 * n_in - 6, 1))
                    cov_w = cov9[:6, :6]
                    if cfg.bias_sigma_px > 0:
                        cov_b = cov9[6:8, 6:8] * factor
                    bias, height_km = nuis[:2], float(nuis[2])
                    height_sig = float(np.sqrt(cov9[8, 8] * factor))
                elif cfg.weighted:
                    R1, t1, cov_w, chi2 = refine_pose_weighted(uv[inl], X[inl], K, est.R, est.t,
                                                               cov_px[inl])
                    factor = max(1.0, chi2 / max(2 * n_in - 6, 1))
                if not cfg.weighted:
                    break
                if use_cc:  # the offsets at the refined pose
                    off = rim_centre_offset_px(X, D_km, K, R1, t1)
                    uv = uv_det - off
                est = replace(est, R=R1, t=t1, cov=cov_w * factor,
                              rms_px=float(np.sqrt(np.mean(np.sum(reprojection_residuals(
                                  uv[inl], X[inl], K, R1, t1) ** 2, axis=1)))))
                cov_px = point_covariance_px(X, K, est.R, est.t, sigma_px=sig, sigma_xy_km=s_xy,
                                             sigma_h_km=s_h)
            m2_all = _mahalanobis2(uv, X, up_unit, cov_px, K, est, height_km=height_km,
                                   bias=bias)
            # re-admission: identify's matches outside RANSAC's one threshold (the larger
            # craters, whose catalogue error is a fraction of D) that pass the chi2 test of the
            # noise model at this pose join the inliers; before any snooping, 3 rounds at most
            if readmit > 0 and n_snooped == 0 and n_readmit_rounds < 3:
                new = ~inl & (m2_all <= chi2_isf(readmit, 2))
                if new.any():
                    inl = inl | new
                    est = replace(est, inliers=inl)
                    n_readmitted += int(new.sum())
                    n_readmit_rounds += 1
                    continue
            # re-association: identify matched at its own (unweighted RANSAC) pose, so what
            # it left out depends on its prior; at this pose the detections it did not match
            # are paired with the catalogue craters it did not match, and the same chi2 test
            # admits them; before any snooping, 2 rounds at most
            if reassoc and n_snooped == 0 and n_reassoc_rounds < 2:
                n_reassoc_rounds += 1
                d_new, c_new = reassociation_candidates(
                    det.uv, det.diameter_px, cat.xyz_km, cat_D_all, K, est, cfg, width=W,
                    height=H, matched_det=rows, matched_cat=cat_rows, rim_centre=use_cc)
                if len(d_new):
                    Xn = rim_plane_points(cat.xyz_km[c_new], cat_D_all[c_new], cfg)
                    Dn = cat_D_all[c_new]
                    sn = detection_sigmas(det.diameter_px[d_new], det.uv_raw[d_new], cfg,
                                          width=W, height=H)
                    sxy_n, sh_n = catalogue_sigmas(Dn, cfg)
                    cov_n = point_covariance_px(Xn, K, est.R, est.t, sigma_px=sn,
                                                sigma_xy_km=sxy_n, sigma_h_km=sh_n)
                    off_n = (rim_centre_offset_px(Xn, Dn, K, est.R, est.t) if use_cc
                             else np.zeros((len(d_new), 2)))
                    up_n = Xn / np.linalg.norm(Xn, axis=1, keepdims=True)
                    m2n = _mahalanobis2(det.uv[d_new] - off_n, Xn, up_n, cov_n, K, est,
                                        height_km=height_km, bias=bias)
                    ok = m2n <= chi2_isf(readmit, 2)
                    if ok.any():
                        def grow(a, b, ok=ok):
                            return np.concatenate([a, b[ok]])

                        ids_n = np.asarray(cat.column("id"), dtype=object)[c_new]
                        rows, cat_rows, cat_ids = grow(rows, d_new), grow(cat_rows, c_new), \
                            grow(cat_ids, ids_n)
                        X, D_km, uv_det = grow(X, Xn), grow(D_km, Dn), grow(uv_det, det.uv[d_new])
                        off, uv = grow(off, off_n), grow(uv, det.uv[d_new] - off_n)
                        sig, s_xy, s_h = grow(sig, sn), grow(s_xy, sxy_n), grow(s_h, sh_n)
                        cov_px, up_unit = grow(cov_px, cov_n), grow(up_unit, up_n)
                        inl = grow(inl, np.ones(len(ok), bool))
                        est = replace(est, inliers=inl)
                        n_reassociated += int(ok.sum())
                        continue
            if snoop <= 0 or n_in - 1 < cfg.min_inliers or n_snooped >= max_snoop:
                break
            m2 = m2_all[inl]
            worst = int(np.argmax(m2))
            if m2[worst] <= chi2_isf(snoop, 2):
                break
            inl = inl.copy()
            inl[np.flatnonzero(inl)[worst]] = False
            est = replace(est, inliers=inl)
            n_snooped += 1
        gsd_km = max(float(np.linalg.norm(est.center_km)) - R_MOON_KM, 1e-3) / K[0, 0]
        sigma_cap = min(cfg.max_position_sigma_km, cfg.max_position_sigma_gsd * gsd_km)
        R0 = np.asarray(prior.cam_from_world_rotation, float)
        C0 = np.asarray(prior.position_km, float)
        X_h = X + height_km * X / np.linalg.norm(X, axis=1, keepdims=True)
        checks = integrity_checks(
            est, uv, X_h, K, width=W, height=H, sigma_px=sig, prior_center_km=C0,
            prior_position_sigma_km=prior.position_sigma_km, prior_R=R0,
            prior_attitude_sigma_deg=prior.attitude_sigma_deg, min_inliers=cfg.min_inliers,
            min_hull_fraction=cfg.min_hull_fraction, chi2_alpha=cfg.chi2_alpha,
            prior_alpha=cfg.prior_alpha, max_position_sigma_km=sigma_cap,
            max_condition=cfg.max_condition, cov_px=cov_px if cfg.weighted else None,
            bias_px=bias if cov_b is not None else None)
        if cov_b is not None:
            checks.append(bias_check(bias, cov_b, bias_sigma_px=cfg.bias_sigma_px,
                                     alpha=cfg.bias_alpha))
        if cfg.weighted:
            J = whitened_system(uv[inl], X[inl], K, est.R, est.t, cov_px[inl])[1]
            info = J.T @ J
            if nuis_on:  # the nuisances marginalised: the bound of this model
                crlb = refine_pose_with_bias(
                    uv[inl], X[inl], K, est.R, est.t, cov_px[inl], n_iter=0,
                    bias_sigma_px=cfg.bias_sigma_px, height_sigma_km=cfg.height_sigma_km)[3][:6, :6]
            else:
                crlb = np.linalg.inv(info)
        else:
            crlb = crlb_pose(X[inl], K, est.R, est.t, sigma_px=sig[inl])
        C = est.center_km
        lat, lon, h = xyz_to_latlon(C)
        cov_c = est.cov[3:, 3:]
        fix.update({
            "n_inliers": est.n_inliers,
            "reprojection_rms_px": float(est.rms_px),
            # the same in the noise model's sigmas (1: as modelled; the larger craters'
            # residuals are pixels, since their catalogue error is a fraction of D)
            "reprojection_rms_normalised": float(np.sqrt(np.mean(m2_all[inl]) / 2)),
            "noise_sigma_px_estimated": float(est.sigma_px),
            "integrity": {c.name: c.to_dict() for c in checks},
            "crlb_position_km": _m(crlb[3:, 3:]),
            "crlb_position_sigma_km": _m(np.sqrt(np.diag(crlb[3:, 3:]))),
            "crlb_attitude_sigma_deg": _m(np.degrees(np.sqrt(np.diag(crlb[:3, :3])))),
            "attitude_cov_rad2": _m(est.cov[:3, :3]),
            "attitude_parameterisation": "R = Exp(phi) R_est, phi in the camera frame (rad)",
            "gsd_nadir_km": gsd_km,
            "bias_px": _m(bias),
            "bias_sigma_px": _m(np.sqrt(np.diag(cov_b))) if cov_b is not None else None,
            "height_bias_km": height_km, "height_bias_sigma_km": height_sig,
            "prior_offset_km": float(np.linalg.norm(C - C0)),
            "prior_offset_deg": rotation_angle_deg(est.R, R0),
            "time_s": float(est.time_s),
        })
        fix["rim_centre_correction"] = use_cc
        fix["n_snooped"] = n_snooped
        fix["n_readmitted"] = n_readmitted
        fix["n_reassociated"] = n_reassociated
        fix["rim_centre_offset_max_px"] = float(np.max(np.linalg.norm(off[inl], axis=1)))
        _write_residuals(ctx.out / "residuals.csv", camera, rows[inl], cat_ids[inl],
                         det.uv_raw[rows[inl]], X[inl], est.R, est.t, off[inl],
                         sigma_px=np.sqrt(np.trace(cov_px[inl], axis1=1, axis2=2) / 2),
                         normalised=np.sqrt(m2_all[inl]), sigma_det_px=sig[inl])
        failed = [c for c in checks if not c.passed]
        if failed:
            reason = "integrity: " + "; ".join(_describe(c) for c in failed)
            return self._no_fix(ctx, fix, reason)
        fix.update({
            "status": "fixed",
            "position_km": _m(C), "position_cov_km2": _m(cov_c),
            "position_sigma_km": _m(np.sqrt(np.diag(cov_c))),
            "cam_from_world_rotation": _m(est.R),
            "latitude_deg": float(lat), "longitude_deg": float(lon), "altitude_km": float(h),
            "seed_xi_eta_zeta": _m(xyz_to_seed(C, unit_radius_km=cfg.seed_unit_radius_km)),
            "seed_unit_radius_km": cfg.seed_unit_radius_km,
        })
        try:  # the fixed camera as an Ames Stereo Pipeline pinhole model
            tsai = asp_pinhole_text(camera, est.R, C)
        except NotRepresentable as exc:
            fix["asp_camera"] = None
            fix["asp_camera_reason"] = str(exc)
        else:
            with atomic_write(ctx.out / "camera.tsai") as fh:
                fh.write(tsai)
            fix["asp_camera"] = "camera.tsai"
        fix["config"] = plain_config(ctx.config)
        write_fix(ctx.out / "fix.json", fix)
        return None

    def _no_fix(self, ctx, fix: dict, reason: str) -> Outcome:
        fix.update({"status": "no_fix", "reason": reason,
                    "config": plain_config(ctx.config)})
        write_fix(ctx.out / "fix.json", fix)
        return Outcome.no_fix(reason)


def _write_residuals(path, camera, det_rows, cat_ids, uv_raw, X, R, t, offset_px, *,
                     sigma_px, normalised, sigma_det_px) -> None:
    """``residuals.csv``: each inlier, detected minus reprojected (the fix's pose, through the
    camera model, plus the rim-ellipse centre offset) in raw image pixels; the match's noise
    (per axis, RMS of the point covariance's two axes, px) and its residual in that noise
    (``sqrt(r^T S^-1 r)``, the common nuisances removed); the detection with the rim-ellipse
    centre offset removed (the image point of the crater's rim-plane centre, the point the
    pose was fitted to) and the detection noise alone (per axis, px)."""
    proj = project_world(camera, Pose(R, t), X)[0] + offset_px
    d = uv_raw - proj
    centre = uv_raw - offset_px
    write_residuals(path, det_rows, cat_ids, {
        "u_px": uv_raw[:, 0], "v_px": uv_raw[:, 1], "du_px": d[:, 0], "dv_px": d[:, 1],
        "u_proj_px": proj[:, 0], "v_proj_px": proj[:, 1], "sigma_px": sigma_px,
        "normalised": normalised, "u_centre_px": centre[:, 0], "v_centre_px": centre[:, 1],
        "sigma_det_px": sigma_det_px})



