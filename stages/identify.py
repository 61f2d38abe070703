"""Stage ``identify``: which catalogue crater each detected crater is.

Reads the ``detect`` stage's ``craters.csv``, the sidecar's prior and camera, and the
catalogue; chooses the tracking or the lost-in-space mode from the prior's uncertainty
(:func:`pipeline.identify.identification.choose_mode`), and writes

* ``matches.csv``: ``detection, catalogue_id, inlier`` (detection = row of craters.csv), then
  ``u_ideal_px, v_ideal_px, residual_px`` (ideal pinhole pixels, residual at the identify pose);
* ``identify.json``: mode, counts, timings and the diagnostics of the mode;
* ``debug.png``: the image at its resolution, in raw pixels, with the detections (red circles),
  the catalogue craters projected with the identify pose, or the prior without one (cyan +),
  and the matched ones (green x).

See ``docs/identify.md``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from pipeline.catalogue.catalogue import catalogue_near, load_catalogue
from pipeline.core.config import plain_config
from pipeline.core.errors import ConfigError
from pipeline.geometry.camera import footprint_reach_km
from pipeline.geometry.selenography import R_MOON_KM
from pipeline.identify.identification import (
    choose_mode,
    identify_lost,
    identify_tracking,
    predict_catalogue,
)
from pipeline.identify.triad_index import (
    INDEX_VERSION,
    IndexParams,
    build_triad_index,
    load_index,
    save_index,
)
from pipeline.io.stagefiles import write_matches
from pipeline.resect.resection import project_points, rim_centre_offset_px
from pipeline.run.stage import Outcome, Stage, StageContext
from stages._fix_inputs import camera_of, detections_of, intrinsics_of, require_prior


@dataclass(frozen=True)
class IdentifyConfig:
    """Options of the identify stage (config section ``identify``)."""

    mode: Literal["auto", "tracking", "lost"] = "auto"
    max_shift_fraction: float = 0.25   # auto: tracking while 3-sigma prior shift < this x width
    sigma_px: float = 1.0              # detection centre noise floor per coordinate, px
    max_error_px: float | None = None  # RANSAC / guided matching threshold, px (None: 4 sigma_px)
    match_sigma_rel: float = 0.03      # a match's centre noise grows by this x its diameter
    #                                    (catalogue + detection; guided matching's gate grows
    #                                    with it: docs/identify.md)
    gate_alpha: float = 1e-4           # tracking: chi2 p-value of the position gates
    size_sigma: float = 0.2            # sigma of log(detected / predicted diameter)
    size_gate_sigma: float = 3.5       # size gate in those sigmas
    min_inliers: int = 8
    min_diameter_km: float = 0.0       # catalogue craters smaller than this are ignored
    method: Literal["pycolmap", "opencv-usac_magsac", "opencv-usac_default",
                    "opencv-ransac"] = "pycolmap"  # RANSAC over poses (OpenCV: the baseline)
    seed: int = 0
    index_path: str = ""               # lost: a prebuilt index; "" = built and cached in OUT
    index_d_min_km: float = 4.0
    index_d_max_km: float = 80.0
    index_side_min_km: float = 10.0
    index_side_max_km: float = 70.0
    index_max_neighbours: int = 20
    lost_n_det_max: int = 100
    lost_neighbours: int = 10          # lost: triads with pairs of each one's nearest (0: all)
    lost_max_tilt_deg: float = 18.0    # lost: camera tilts tried when the nadir model fails
    lost_tilt_step_deg: float = 6.0
    lost_ratio_tol: float = 0.015
    lost_size_log_tol: float = 0.35
    lost_max_hypotheses: int = 4000
    lost_verify_px: float = 6.0
    lost_nadir_tol_km: float = 15.0
    lost_n_det_first: int = 0          # lost: a first pass with this many largest (0: none)
    rim_centre_correction: bool = True # guided matching with the rim-ellipse centre offset
    debug_picture: bool = True

    #: the interval each number must lie in (pipeline.core.config: checked when loaded)
    RANGES: ClassVar[dict[str, str]] = {
        "max_shift_fraction": "(0, inf)", "sigma_px": "(0, inf)", "max_error_px": "(0, inf)",
        "match_sigma_rel": "[0, inf)", "gate_alpha": "(0, 1)", "size_sigma": "(0, inf)",
        "size_gate_sigma": "(0, inf]", "min_inliers": "[3, inf)", "min_diameter_km": "[0, inf)",
        "seed": "[0, inf)", "index_d_min_km": "[0, inf)", "index_d_max_km": "(0, inf]",
        "index_side_min_km": "[0, inf)", "index_side_max_km": "(0, inf)",
        "index_max_neighbours": "[2, inf)", "lost_n_det_max": "[3, inf)",
        "lost_neighbours": "[0, inf)", "lost_max_tilt_deg": "[0, 90)",
        "lost_tilt_step_deg": "(0, 90]", "lost_ratio_tol": "(0, inf)",
        "lost_size_log_tol": "(0, inf)", "lost_max_hypotheses": "[1, inf)",
        "lost_verify_px": "(0, inf)", "lost_nadir_tol_km": "(0, inf]",
        "lost_n_det_first": "[0, inf)"}
    #: pairs of keys whose first must not exceed the second (checked when loaded)
    ORDERED: ClassVar[tuple[tuple[str, str], ...]] = (
        ("index_d_min_km", "index_d_max_km"), ("index_side_min_km", "index_side_max_km"))

    @property
    def inlier_px(self) -> float:
        """The RANSAC / guided matching threshold, px: ``max_error_px``, or by default 4
        ``sigma_px`` (measured: a fixed 4 px truncates 2 px noise, whose covariances come out
        too small, docs/identify.md)."""
        return float(self.max_error_px) if self.max_error_px is not None else 4.0 * self.sigma_px

    @property
    def gate_rel(self) -> float:
        """Growth of the guided matching's gate with the predicted diameter ``D`` (px): the
        gate is ``hypot(inlier_px, gate_rel * D)``, the same number of sigmas for every match
        under the noise ``hypot(sigma_px, match_sigma_rel * D)``."""
        return self.inlier_px / self.sigma_px * self.match_sigma_rel


def index_params(cfg: IdentifyConfig) -> IndexParams:
    """The triad index parameters of a config."""
    return IndexParams(d_min_km=cfg.index_d_min_km, d_max_km=cfg.index_d_max_km,
                       side_min_km=cfg.index_side_min_km, side_max_km=cfg.index_side_max_km,
                       max_neighbours=cfg.index_max_neighbours)


def index_cache_key(params: IndexParams, catalogue_digest: str) -> str:
    """Key of a cached index: version, parameters and catalogue digest."""
    text = json.dumps({"version": INDEX_VERSION, "params": asdict(params),
                       "catalogue": catalogue_digest}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def get_index(cfg: IdentifyConfig, cat, cat_path: Path, cache_root: Path, log):
    """Load the configured index, or the cached one for this catalogue, or build and cache it."""
    if cfg.index_path:
        return load_index(cfg.index_path)
    from pipeline.run.store import resource_digest

    digest = resource_digest(cat_path)
    params = index_params(cfg)
    name = f"v{INDEX_VERSION}-{index_cache_key(params, digest)}.npz"
    path = cache_root / "_cache" / "triad_index" / name
    if path.is_file():
        return load_index(path)
    log.info("building the triad index of %s into %s", cat_path, path)
    try:
        index = build_triad_index(cat.xyz_km, cat.column("diameter_km"), cat.column("id"),
                                  params=params, catalogue_digest=digest)
    except ValueError as exc:  # the settings select no triads from this catalogue
        raise ConfigError(cat_path, f"identify.index_*: {exc}") from None
    save_index(index, path)
    return index


class Identify(Stage):
    """Identify detected craters in the catalogue (tracking or lost-in-space)."""

    name = "identify"
    version = 11  # 11: tracking stops trying pre-alignments once a pose explains half of
    #              its candidates' detections (trn_dense stage time about halved; the same
    #              matches on every benchmark frame); 10: debug.png drawn with OpenCV in raw
    #              pixels (AS15-M-0297: stage 0.39 -> 0.17 s; matches as in 9); 9: tracking
    #              pre-alignment by a Hough vote too, the pose with the most inliers kept;
    #              8: the tracking footprint at the prior's attitude; 7: guided matching's
    #              gate grows with D; 6: inlier threshold 4 sigma_px by default; 5: lost
    #              query of local triads, tilts
    needs = ("detect",)
    Config = IdentifyConfig
    uses = ("image", "meta", "catalogue")

    @classmethod
    def preflight(cls, config: IdentifyConfig, sidecar) -> None:
        """A prebuilt triad index named by ``index_path`` exists."""
        if config.index_path and not Path(config.index_path).is_file():
            raise ConfigError(config.index_path, "identify.index_path: triad index not found")

    def run(self, ctx: StageContext) -> Outcome | None:
        cfg: IdentifyConfig = ctx.config
        if not cfg.sigma_px > 0 or cfg.match_sigma_rel < 0:
            from pipeline.core.errors import ConfigError

            raise ConfigError(None, f"identify.sigma_px must be > 0 and identify.match_sigma_rel "
                              f">= 0, got {cfg.sigma_px} and {cfg.match_sigma_rel}")
        camera = camera_of(ctx)
        K = intrinsics_of(camera)
        W, H = int(camera.width), int(camera.height)
        det = detections_of(ctx, camera, K)
        prior = require_prior(ctx)
        C0 = np.asarray(prior.position_km, float)
        R0 = np.asarray(prior.cam_from_world_rotation, float)
        alt = float(np.linalg.norm(C0) - R_MOON_KM)
        mode = cfg.mode
        if mode == "auto":
            mode = choose_mode(prior.position_sigma_km, prior.attitude_sigma_deg,
                               altitude_km=alt, f_px=K[0, 0], width=W,
                               max_shift_fraction=cfg.max_shift_fraction)
        cat = load_catalogue(ctx.resources["catalogue"])
        ids = cat.column("id")
        # (tracking: the footprint at the prior's attitude, whose far side reaches beyond a
        # nadir view's when the camera is tilted; lost: a nadir view tilted as the query's
        # tilt search allows)
        reach = footprint_reach_km(
            C0, K, W, H, extra_km=4 * prior.position_sigma_km,
            cam_from_world=R0 if mode == "tracking" else None,
            tilt_deg=cfg.lost_max_tilt_deg if mode == "lost" else 0.0)
        rows = catalogue_near(cat, C0, reach_km=reach, min_diameter_km=cfg.min_diameter_km)
        xyz = cat.xyz_km[rows]
        dkm = np.asarray(cat.column("diameter_km"), float)[rows]
        summary = {"mode": mode, "n_detected": len(det), "n_catalogue_near": int(len(rows)),
                   "inlier_px": cfg.inlier_px, "gate_rel": cfg.gate_rel,
                   "config": plain_config(ctx.config)}
        if len(det) < cfg.min_inliers:
            res = None
            reason = f"only {len(det)} craters detected (< {cfg.min_inliers})"
        elif mode == "tracking":
            res = identify_tracking(
                det.uv, det.diameter_px, xyz, dkm, K, width=W, height=H, prior_R=R0,
                prior_C=C0, position_sigma_km=prior.position_sigma_km,
                attitude_sigma_deg=prior.attitude_sigma_deg, sigma_px=cfg.sigma_px,
                gate_alpha=cfg.gate_alpha, size_sigma=cfg.size_sigma,
                size_gate_sigma=cfg.size_gate_sigma, max_error_px=cfg.inlier_px,
                min_inliers=cfg.min_inliers, method=cfg.method, seed=cfg.seed,
                rim_centre=cfg.rim_centre_correction, error_rel=cfg.gate_rel)
            reason = res.reason
        else:
            if cfg.lost_max_tilt_deg > 0 and cfg.min_inliers < 8:
                from pipeline.core.errors import ConfigError

                raise ConfigError(None, f"identify.min_inliers is {cfg.min_inliers}: lost-in-space "
                                  "with the tilt search (lost_max_tilt_deg > 0) needs at least 8 "
                                  "(with 6 it identified random detections: docs/identify.md)")
            index = get_index(cfg, cat, ctx.resources["catalogue"], ctx.out.parents[2], ctx.log)
            if len(index.ids) and len(index.ids) == len(ids) and not np.array_equal(
                    index.ids.astype(object), ids):
                from pipeline.core.errors import InputError

                raise InputError(cfg.index_path, "triad index built from another catalogue")
            res = identify_lost(
                det.uv, det.diameter_px, cat.xyz_km, np.asarray(cat.column("diameter_km"),
                                                                float), K, index,
                width=W, height=H, prior_C=C0, position_sigma_km=prior.position_sigma_km,
                n_det_max=cfg.lost_n_det_max, ratio_tol=cfg.lost_ratio_tol,
                size_log_tol=cfg.lost_size_log_tol, max_hypotheses=cfg.lost_max_hypotheses,
                verify_px=cfg.lost_verify_px, nadir_tol_km=cfg.lost_nadir_tol_km,
                max_error_px=cfg.inlier_px,
                min_inliers=cfg.min_inliers, method=cfg.method, seed=cfg.seed,
                rim_centre=cfg.rim_centre_correction,
                n_det_first=cfg.lost_n_det_first, neighbours=cfg.lost_neighbours,
                max_tilt_deg=cfg.lost_max_tilt_deg, tilt_step_deg=cfg.lost_tilt_step_deg,
                error_rel=cfg.gate_rel)
            rows = np.arange(len(cat))  # lost mode indexes the whole catalogue
            xyz = cat.xyz_km
            dkm = np.asarray(cat.column("diameter_km"), float)
            reason = res.reason
        if res is not None and res:
            pairs, inl, pose = res.pairs, res.inlier, res.pose
            pred = project_points(K, pose.R, pose.t, xyz[pairs[:, 1]])[0]
            if cfg.rim_centre_correction:
                pred = pred + rim_centre_offset_px(xyz[pairs[:, 1]], dkm[pairs[:, 1]], K,
                                                   pose.R, pose.t)
            resid = np.linalg.norm(det.uv[pairs[:, 0]] - pred, axis=1)
            write_matches(ctx.out / "matches.csv", pairs[:, 0], ids[rows[pairs[:, 1]]], inl,
                          {"u_ideal_px": det.uv[pairs[:, 0], 0],
                           "v_ideal_px": det.uv[pairs[:, 0], 1], "residual_px": resid})
            summary.update({"n_candidates": res.n_candidates, "n_matches": int(len(pairs)),
                            "n_inliers": res.n_inliers, "time_s": res.time_s,
                            "info": res.info, "status": "ok"})
        else:
            write_matches(ctx.out / "matches.csv", np.zeros(0, int), np.zeros(0, object),
                          np.zeros(0, bool))
            summary.update({"status": "no_fix", "reason": reason,
                            "info": {} if res is None else res.info})
        (ctx.out / "identify.json").write_text(json.dumps(summary, indent=2, default=float))
        if cfg.debug_picture:
            pose = res.pose if (res is not None and res) else None
            _debug_picture(ctx, camera, det, xyz, dkm, K, R0, C0, pose,
                           res.pairs if pose is not None else None)
        if res is None or not res:
            return Outcome.no_fix(f"identify: {reason}")
        return None


def _debug_picture(ctx, camera, det, xyz, dkm, K, R0, C0, pose, pairs) -> None:
    """debug.png at the image's resolution, in its raw pixels: the detections (red circles
    of their diameter), the catalogue craters projected with the identify pose, or the prior
    without one (cyan +), and the matched ones (green x)."""
    import cv2

    from pipeline.geometry.camera import Pose, project_world
    from pipeline.io.imageio import read_image, stretch_u8, write_png

    W, H = int(camera.width), int(camera.height)
    try:
        img, _ = read_image(ctx.image_path)
    except Exception:  # noqa: BLE001 - a debug picture never fails the stage
        img = np.zeros((H, W))
    rgb = np.ascontiguousarray(cv2.cvtColor(stretch_u8(img), cv2.COLOR_GRAY2RGB))
    R, C = (pose.R, pose.center_km) if pose is not None else (R0, C0)
    idx, _, _ = predict_catalogue(xyz, dkm, K, R, C, width=W, height=H)

    view = Pose.from_center(R, C)

    def raw_px(points):  # Moon-fixed points (in front of the camera) -> raw pixels
        return project_world(camera, view, points)[0].reshape(-1, 2)

    def px(uv):  # continuous pixel coordinates (centre of [0, 0] at 0.5) -> cv2's, finite
        uv = np.asarray(uv, float).reshape(-1, 2)
        ok = np.all(np.isfinite(uv), axis=1)
        return [tuple(p) for p in np.rint(uv[ok] - 0.5).astype(int).tolist()], ok

    s = max(1, round(max(W, H) / 1000))  # line width and marker size follow the image
    centres, ok = px(det.uv_raw)
    radii = np.maximum(3, np.rint(np.asarray(det.diameter_px, float)[ok] / 2)).astype(int)
    for c, r in zip(centres, radii.tolist(), strict=True):
        cv2.circle(rgb, c, r, (255, 60, 60), s, cv2.LINE_AA)
    for c in px(raw_px(xyz[idx]))[0]:
        cv2.drawMarker(rgb, c, (0, 255, 255), cv2.MARKER_CROSS, 7 * s, s)
    n_matched = 0
    if pairs is not None and len(pairs):
        for c in px(raw_px(xyz[pairs[:, 1]]))[0]:
            cv2.drawMarker(rgb, c, (0, 255, 0), cv2.MARKER_TILTED_CROSS, 11 * s, s)
        n_matched = len(pairs)
    legend = [(f"detections ({len(det)})", (255, 60, 60)),
              (f"catalogue, {'fix pose' if pose is not None else 'prior'} ({len(idx)})",
               (0, 255, 255)), (f"matched ({n_matched})", (0, 255, 0))]
    line, bottom = 22 * s, rgb.shape[0]
    cv2.rectangle(rgb, (0, bottom - line * len(legend) - 8 * s), (260 * s, bottom), (0, 0, 0),
                  -1)
    for k, (text, col) in enumerate(legend):
        org = (8 * s, bottom - 8 * s - line * (len(legend) - 1 - k))
        cv2.putText(rgb, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.55 * s, col, s, cv2.LINE_AA)
    write_png(ctx.out / "debug.png", rgb)
