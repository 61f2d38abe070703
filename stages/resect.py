"""Stage ``resect``: the camera pose from the identified craters, its covariance and Cramer-Rao
bound, the integrity checks, and ``fix.json`` (schema ``selenofix.fix/1``).

Reads ``craters.csv`` (detect), ``matches.csv`` (identify), the catalogue and the sidecar;
estimates the pose with a robust resection on the matches (pycolmap by default), and writes
``fix.json``: ``status: fixed`` when every integrity check passes, with the declared precision
of the position; else ``status: no_fix`` with the failed checks (each with its value and limit)
and the estimate kept as ``rejected_estimate`` (no position claimed). See ``docs/resect.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from pipeline.catalogue.catalogue import load_catalogue
from pipeline.core.config import plain_config
from pipeline.geometry.camera import Pose, project_world
from pipeline.geometry.selenography import SEED_UNIT_RADIUS_KM, xyz_to_latlon, xyz_to_seed
from pipeline.identify.identification import guided_matching
from pipeline.io.asp_camera import NotRepresentable, asp_pinhole_text
from pipeline.io.atomic import atomic_write
from pipeline.io.stagefiles import FIX_SCHEMA, read_matches, write_fix, write_residuals
from pipeline.resect.noise import NoiseModel
from pipeline.resect.refine import (
    Observations,
    Resection,
    ResectOptions,
    fix_checks,
    nadir_gsd_km,
    pose_bound,
    position_precision,
    resect,
)
from pipeline.resect.resection import rotation_angle_deg
from pipeline.run.stage import Outcome, Stage, StageContext
from stages._fix_inputs import camera_of, detections_of, intrinsics_of, require_prior

_CHECK_TEXT = {
    "inliers": "{v:.0f} inliers, fewer than {t:.0f}",
    "spread": "inliers cover {v:.3g} of the image, less than {t:.3g}",
    "residuals_chi2": "residuals too large for the noise model (p = {v:.2g} < {t:.2g})",
    "prior_position": "position disagrees with the prior (p = {v:.2g} < {t:.2g})",
    "prior_attitude": "attitude disagrees with the prior (p = {v:.2g} < {t:.2g})",
    "position_sigma": "position sigma {v:.3g} km over the limit {t:.3g} km",
    "sigma_vs_prior": "position sigma {v:.3g} km does not improve enough on the prior "
                      "(limit {t:.3g} km)",
    "conditioning": "ill-conditioned geometry (condition {v:.3g} > {t:.3g})",
    "bias": "common image shift beyond its prior (p = {v:.2g} < {t:.2g})",
}

_N = NoiseModel
_O = ResectOptions


@dataclass(frozen=True)
class ResectConfig:
    """Options of the resect stage (config section ``resect``): each key is the field of the
    same name of :class:`pipeline.resect.refine.ResectOptions` or of its
    :class:`pipeline.resect.noise.NoiseModel` (documented there, defaults from there), and
    ``seed_unit_radius_km``, the unit of the seed paper's xi, eta, zeta in ``fix.json``."""

    method: Literal["pycolmap", "opencv-usac_magsac", "opencv-usac_default",
                    "opencv-ransac"] = _O.method
    sigma_px: float = _N.sigma_px
    sigma_rel: float = _N.sigma_rel
    sigma_border_rel: float = _N.sigma_border_rel
    sigma_border_radii: float = _N.sigma_border_radii
    cat_sigma_xy_rel: float = _N.cat_sigma_xy_rel
    cat_sigma_h_rel: float = _N.cat_sigma_h_rel
    cat_sigma_h_max_km: float = _N.cat_sigma_h_max_km
    cat_sigma_km: float = _N.cat_sigma_km
    cat_sigma_h_floor_km: float = _N.cat_sigma_h_floor_km
    cat_rim_height_rel: float = _N.cat_rim_height_rel
    cat_rim_height_max_km: float = _N.cat_rim_height_max_km
    rim_centre_correction: bool = _O.rim_centre_correction
    snoop_alpha: float = _O.snoop_alpha
    readmit_alpha: float = _O.readmit_alpha
    reassociate: bool = _O.reassociate
    reassociate_size_log: float = _O.reassociate_size_log
    weighted: bool = _O.weighted
    bias_sigma_px: float = _O.bias_sigma_px
    height_sigma_km: float = _O.height_sigma_km
    bias_alpha: float = _O.bias_alpha
    max_error_px: float = _O.max_error_px
    min_inliers: int = _O.min_inliers
    min_hull_fraction: float = _O.min_hull_fraction
    chi2_alpha: float = _O.chi2_alpha
    prior_alpha: float = _O.prior_alpha
    max_position_sigma_prior: float = _O.max_position_sigma_prior
    max_position_sigma_km: float = _O.max_position_sigma_km
    max_position_sigma_gsd: float = _O.max_position_sigma_gsd
    max_condition: float = _O.max_condition
    track_axis: Literal["u", "v"] = _O.track_axis
    seed_unit_radius_km: float = SEED_UNIT_RADIUS_KM
    seed: int = _O.seed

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
        "max_position_sigma_prior": "(0, inf]",
        "seed_unit_radius_km": "(0, inf)", "seed": "[0, inf)"}

    def options(self) -> ResectOptions:
        """The library's options of this section."""
        return ResectOptions.from_config(self)


def _m(a) -> list:
    return np.asarray(a, float).round(12).tolist()


class Resect(Stage):
    """Robust resection, covariance, CRLB and integrity: the fix."""

    name = "resect"
    version = 8
    needs = ("detect", "identify")
    Config = ResectConfig
    uses = ("meta", "catalogue")

    def run(self, ctx: StageContext) -> Outcome | None:
        cfg: ResectConfig = ctx.config
        opts = cfg.options()
        camera = camera_of(ctx)
        K = intrinsics_of(camera)
        det = detections_of(ctx, camera, K)
        prior = require_prior(ctx)
        rows, cat_ids, _ = read_matches(ctx.inputs["identify"] / "matches.csv")
        fix = {"schema": FIX_SCHEMA, "image_id": ctx.image_id, "frame": "MOON_ME",
               "n_detected": len(det), "n_candidates": int(len(rows)), "n_inliers": 0,
               "method": cfg.method}
        if len(rows) < cfg.min_inliers:
            return self._no_fix(ctx, fix, f"only {len(rows)} matches from identify",
                                [_failed("matches", len(rows), cfg.min_inliers)])
        cat = load_catalogue(ctx.resources["catalogue"])
        cat_rows = cat.rows_of_ids(cat_ids)
        missing = cat_ids[cat_rows < 0]
        if len(missing):
            return self._no_fix(ctx, fix, f"{len(missing)} matched ids not in the catalogue "
                                          f"(e.g. {missing[0]!r})",
                                [_failed("catalogue_ids", len(missing), 0)])
        obs = Observations(det.uv, det.uv_raw, det.diameter_px, cat.xyz_km,
                           np.asarray(cat.column("diameter_km"), float),
                           np.asarray(cat.column("id"), dtype=object), K,
                           int(camera.width), int(camera.height))
        res = resect(obs, rows, cat_rows, options=opts, match_at_pose=guided_matching)
        if not res:
            return self._no_fix(ctx, fix, f"resection failed: {res.reason}",
                                [_failed("resection", None, None, res.reason)])
        radius_km = ctx.settings.body.radius_km
        checks = fix_checks(res, obs, prior_center_km=prior.position_km,
                            prior_position_sigma_km=prior.position_sigma_km,
                            prior_R=prior.cam_from_world_rotation,
                            prior_attitude_sigma_deg=prior.attitude_sigma_deg, options=opts,
                            radius_km=radius_km)
        gsd_km = nadir_gsd_km(res.est.center_km, K, radius_km=radius_km)
        fix.update(_estimate_fields(res, checks, pose_bound(res, K, options=opts), prior,
                                    gsd_km=gsd_km, rim_centre=opts.rim_centre_correction))
        _write_residuals(ctx.out / "residuals.csv", camera, det.uv_raw, res)
        estimate = _position_fields(res, gsd_km=gsd_km, radius_km=radius_km, cfg=cfg)
        failed = [c for c in checks if not c.passed]
        if failed:
            reason = "integrity: " + "; ".join(_describe(c) for c in failed)
            fix["rejected_estimate"] = {
                "note": "not a fix: the estimate that failed the checks in failed_checks",
                **estimate}
            return self._no_fix(ctx, fix, reason, [_failed(c.name, c.value, c.threshold,
                                                           _describe(c)) for c in failed])
        fix.update({"status": "fixed", **estimate})
        fix.update(_asp_camera(ctx.out, camera, res.est))
        fix["config"] = plain_config(ctx.config)
        write_fix(ctx.out / "fix.json", fix)
        return None

    def _no_fix(self, ctx, fix: dict, reason: str, failed: list[dict]) -> Outcome:
        fix.update({"status": "no_fix", "reason": reason, "failed_checks": failed,
                    "config": plain_config(ctx.config)})
        write_fix(ctx.out / "fix.json", fix)
        return Outcome.no_fix(reason)


def _describe(check) -> str:
    """One readable phrase for a failed integrity check (its name, value and threshold)."""
    text = _CHECK_TEXT.get(check.name, check.name + " {v:.4g} vs {t:.4g}")
    return f"{check.name}: {text.format(v=check.value, t=check.threshold)}"


def _failed(name: str, value, limit, text: str = "") -> dict:
    """One entry of a no_fix's ``failed_checks``: the check, its value and its limit."""
    def num(x):
        return None if x is None or not np.isfinite(float(x)) else float(x)

    return {"check": name, "value": num(value), "limit": num(limit), "text": text}


def _position_fields(res: Resection, *, gsd_km: float, radius_km: float,
                     cfg: ResectConfig) -> dict:
    """The position and attitude of an estimate with their covariance and its declared
    precision (:func:`pipeline.resect.refine.position_precision`): the fix of a ``fixed``
    image, the ``rejected_estimate`` of a ``no_fix``."""
    C = res.est.center_km
    lat, lon, h = xyz_to_latlon(C, radius_km=radius_km)
    cov_c = res.est.cov[3:, 3:]
    return {
        "position_km": _m(C), "position_cov_km2": _m(cov_c),
        "position_sigma_km": _m(np.sqrt(np.diag(cov_c))),
        "cam_from_world_rotation": _m(res.est.R),
        "latitude_deg": float(lat), "longitude_deg": float(lon), "altitude_km": float(h),
        "seed_xi_eta_zeta": _m(xyz_to_seed(C, unit_radius_km=cfg.seed_unit_radius_km)),
        "seed_unit_radius_km": cfg.seed_unit_radius_km,
        "precision": position_precision(cov_c, C, res.est.R, gsd_km=gsd_km,
                                        track_axis=cfg.track_axis),
    }


def _estimate_fields(res: Resection, checks, crlb, prior, *, gsd_km: float,
                     rim_centre: bool) -> dict:
    """The ``fix.json`` fields of an estimate, fixed or not: counts, residual statistics,
    integrity checks, CRLB, attitude covariance, nuisances, offset from the prior."""
    est, m = res.est, res.matches
    inl = m.inliers
    C = est.center_km
    return {
        "n_inliers": est.n_inliers,
        "reprojection_rms_px": float(est.rms_px),
        # the same in the noise model's sigmas (1: as modelled; the larger craters'
        # residuals are pixels, since their catalogue error is a fraction of D)
        "reprojection_rms_normalised": float(np.sqrt(np.mean(res.m2[inl]) / 2)),
        "noise_sigma_px_estimated": float(est.sigma_px),
        "integrity": {c.name: c.to_dict() for c in checks},
        "crlb_position_km": _m(crlb[3:, 3:]),
        "crlb_position_sigma_km": _m(np.sqrt(np.diag(crlb[3:, 3:]))),
        "crlb_attitude_sigma_deg": _m(np.degrees(np.sqrt(np.diag(crlb[:3, :3])))),
        "attitude_cov_rad2": _m(est.cov[:3, :3]),
        "attitude_parameterisation": "R = Exp(phi) R_est, phi in the camera frame (rad)",
        "gsd_nadir_km": gsd_km,
        "bias_px": _m(res.bias_px),
        "bias_sigma_px": (_m(np.sqrt(np.diag(res.bias_cov_px2)))
                          if res.bias_cov_px2 is not None else None),
        "height_bias_km": res.height_km, "height_bias_sigma_km": res.height_sigma_km,
        "prior_offset_km": float(np.linalg.norm(C - np.asarray(prior.position_km, float))),
        "prior_offset_deg": rotation_angle_deg(est.R, np.asarray(prior.cam_from_world_rotation,
                                                                 float)),
        "time_s": float(est.time_s),
        "rim_centre_correction": rim_centre,
        "n_snooped": res.n_snooped,
        "n_readmitted": res.n_readmitted,
        "n_reassociated": res.n_reassociated,
        "rim_centre_offset_max_px": float(np.max(np.linalg.norm(m.offset_px[inl], axis=1))),
    }


def _asp_camera(out, camera, est) -> dict:
    """The fixed camera as an Ames Stereo Pipeline pinhole model (``camera.tsai``), or why
    it cannot be one."""
    try:
        tsai = asp_pinhole_text(camera, est.R, est.center_km)
    except NotRepresentable as exc:
        return {"asp_camera": None, "asp_camera_reason": str(exc)}
    with atomic_write(out / "camera.tsai") as fh:
        fh.write(tsai)
    return {"asp_camera": "camera.tsai"}


def _write_residuals(path, camera, det_uv_raw, res: Resection) -> None:
    """``residuals.csv``: each inlier, detected minus reprojected (the fix's pose, through the
    camera model, plus the rim-ellipse centre offset) in raw image pixels; the match's noise
    (per axis, RMS of the point covariance's two axes, px) and its residual in that noise
    (``sqrt(r^T S^-1 r)``, the common nuisances removed); the detection with the rim-ellipse
    centre offset removed (the image point of the crater's rim-plane centre, the point the
    pose was fitted to) and the detection noise alone (per axis, px)."""
    m = res.matches.take(res.matches.inliers)
    uv_raw = det_uv_raw[m.det]
    proj = project_world(camera, Pose(res.est.R, res.est.t), m.xyz_km)[0] + m.offset_px
    d = uv_raw - proj
    centre = uv_raw - m.offset_px
    write_residuals(path, m.det, m.ids, {
        "u_px": uv_raw[:, 0], "v_px": uv_raw[:, 1], "du_px": d[:, 0], "dv_px": d[:, 1],
        "u_proj_px": proj[:, 0], "v_proj_px": proj[:, 1],
        "sigma_px": np.sqrt(np.trace(m.cov_px, axis1=1, axis2=2) / 2),
        "normalised": np.sqrt(res.m2[res.matches.inliers]), "u_centre_px": centre[:, 0],
        "v_centre_px": centre[:, 1], "sigma_det_px": m.sigma_px})
