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

from pipeline.catalogue.catalogue import load_catalogue
from pipeline.core.config import plain_config
from pipeline.core.errors import ConfigError, InputError
from pipeline.identify.frame import FrameIdentification, frame_mode, identify_frame
from pipeline.identify.identification import predict_catalogue
from pipeline.identify.options import (
    IdentifyOptions,
    LostOptions,
    MatchOptions,
    TrackingOptions,
)
from pipeline.identify.triad_index import (
    INDEX_VERSION,
    IndexParams,
    build_triad_index,
    load_index,
    save_index,
)
from pipeline.io.stagefiles import write_matches
from pipeline.run.stage import Outcome, Stage, StageContext
from stages._fix_inputs import camera_of, detections_of, intrinsics_of, require_prior


@dataclass(frozen=True)
class IdentifyConfig:
    """Options of the identify stage (config section ``identify``); the defaults are those of
    :mod:`pipeline.identify.options` (and of the triad index's ``IndexParams``)."""

    mode: Literal["auto", "tracking", "lost"] = IdentifyOptions.mode
    #: auto: tracking while the 3-sigma prior shift < this x width
    max_shift_fraction: float = IdentifyOptions.max_shift_fraction
    #: scale of identify's gates per coordinate, px: the tracking gates' detection term, and
    #: x 4 the RANSAC / guided matching threshold (wider than the detection noise that
    #: resect.sigma_px measures, so that the gates keep a noisier detector's matches)
    gate_sigma_px: float = MatchOptions.gate_sigma_px
    #: RANSAC / guided matching threshold, px (None: 4 gate_sigma_px)
    max_error_px: float | None = MatchOptions.max_error_px
    #: a match's centre noise grows by this x its diameter (catalogue + detection): guided
    #: matching's gate grows with it (docs/identify.md)
    match_sigma_rel: float = MatchOptions.match_sigma_rel
    gate_alpha: float = TrackingOptions.gate_alpha  # tracking: chi2 p-value of the gates
    size_sigma: float = TrackingOptions.size_sigma  # sigma of log(detected / predicted D)
    size_gate_sigma: float = TrackingOptions.size_gate_sigma  # size gate in those sigmas
    min_inliers: int = MatchOptions.min_inliers
    #: catalogue craters smaller than this are ignored
    min_diameter_km: float = IdentifyOptions.min_diameter_km
    #: RANSAC over poses (OpenCV: the baseline)
    method: Literal["pycolmap", "opencv-usac_magsac", "opencv-usac_default",
                    "opencv-ransac"] = MatchOptions.method
    seed: int = MatchOptions.seed
    index_path: str = ""  # lost: a prebuilt index; "" = built and cached in OUT
    index_d_min_km: float = IndexParams.d_min_km
    index_d_max_km: float = IndexParams.d_max_km
    index_side_min_km: float = IndexParams.side_min_km
    index_side_max_km: float = IndexParams.side_max_km
    index_max_neighbours: int = IndexParams.max_neighbours
    lost_n_det_max: int = LostOptions.n_det_max
    #: lost: triads with pairs of each one's nearest neighbours (0: all)
    lost_neighbours: int = LostOptions.neighbours
    #: lost: camera tilts tried when the nadir model fails
    lost_max_tilt_deg: float = LostOptions.max_tilt_deg
    lost_tilt_step_deg: float = LostOptions.tilt_step_deg
    lost_ratio_tol: float = LostOptions.ratio_tol
    lost_size_log_tol: float = LostOptions.size_log_tol
    lost_max_hypotheses: int = LostOptions.max_hypotheses
    lost_verify_px: float = LostOptions.verify_px
    lost_nadir_tol_km: float = LostOptions.nadir_tol_km
    #: lost: a first pass with this many largest detections (0: none)
    lost_n_det_first: int = LostOptions.n_det_first
    #: guided matching with the rim-ellipse centre offset
    rim_centre_correction: bool = MatchOptions.rim_centre
    debug_picture: bool = True

    #: the interval each number must lie in (pipeline.core.config: checked when loaded)
    RANGES: ClassVar[dict[str, str]] = {
        "max_shift_fraction": "(0, inf)", "gate_sigma_px": "(0, inf)",
        "max_error_px": "(0, inf)", "match_sigma_rel": "[0, inf)", "gate_alpha": "(0, 1)",
        "size_sigma": "(0, inf)", "size_gate_sigma": "(0, inf]", "min_inliers": "[3, inf)",
        "min_diameter_km": "[0, inf)", "seed": "[0, inf)", "index_d_min_km": "[0, inf)",
        "index_d_max_km": "(0, inf]", "index_side_min_km": "[0, inf)",
        "index_side_max_km": "(0, inf)", "index_max_neighbours": "[2, inf)",
        "lost_n_det_max": "[3, inf)", "lost_neighbours": "[0, inf)",
        "lost_max_tilt_deg": "[0, 90)", "lost_tilt_step_deg": "(0, 90]",
        "lost_ratio_tol": "(0, inf)", "lost_size_log_tol": "(0, inf)",
        "lost_max_hypotheses": "[1, inf)", "lost_verify_px": "(0, inf)",
        "lost_nadir_tol_km": "(0, inf]", "lost_n_det_first": "[0, inf)"}
    #: pairs of keys whose first must not exceed the second (checked when loaded)
    ORDERED: ClassVar[tuple[tuple[str, str], ...]] = (
        ("index_d_min_km", "index_d_max_km"), ("index_side_min_km", "index_side_max_km"))
    #: keys of earlier configurations and the key that holds their value now
    RENAMED: ClassVar[dict[str, str]] = {"sigma_px": "gate_sigma_px"}

    def options(self) -> IdentifyOptions:
        """The options of :func:`pipeline.identify.frame.identify_frame` this section sets."""
        match = MatchOptions(
            gate_sigma_px=self.gate_sigma_px, max_error_px=self.max_error_px,
            match_sigma_rel=self.match_sigma_rel, min_inliers=self.min_inliers,
            method=self.method, seed=self.seed, rim_centre=self.rim_centre_correction)
        tracking = TrackingOptions(gate_alpha=self.gate_alpha, size_sigma=self.size_sigma,
                                   size_gate_sigma=self.size_gate_sigma)
        lost = LostOptions(
            n_det_max=self.lost_n_det_max, neighbours=self.lost_neighbours,
            ratio_tol=self.lost_ratio_tol, size_log_tol=self.lost_size_log_tol,
            max_hypotheses=self.lost_max_hypotheses, verify_px=self.lost_verify_px,
            nadir_tol_km=self.lost_nadir_tol_km, n_det_first=self.lost_n_det_first,
            max_tilt_deg=self.lost_max_tilt_deg, tilt_step_deg=self.lost_tilt_step_deg)
        return IdentifyOptions(mode=self.mode, max_shift_fraction=self.max_shift_fraction,
                               min_diameter_km=self.min_diameter_km, match=match,
                               tracking=tracking, lost=lost)

    def index_params(self) -> IndexParams:
        """The triad index parameters this section sets."""
        return IndexParams(d_min_km=self.index_d_min_km, d_max_km=self.index_d_max_km,
                           side_min_km=self.index_side_min_km,
                           side_max_km=self.index_side_max_km,
                           max_neighbours=self.index_max_neighbours)


def check_settings(cfg: IdentifyConfig, mode: str) -> None:
    """What the intervals of ``RANGES`` cannot say (a section built in code skips them):
    ConfigError naming the key."""
    if not cfg.gate_sigma_px > 0 or cfg.match_sigma_rel < 0:
        raise ConfigError(None, f"identify.gate_sigma_px must be > 0 and "
                          f"identify.match_sigma_rel >= 0, got {cfg.gate_sigma_px} and "
                          f"{cfg.match_sigma_rel}")
    if mode == "lost" and cfg.lost_max_tilt_deg > 0 and cfg.min_inliers < 8:
        raise ConfigError(None, f"identify.min_inliers is {cfg.min_inliers}: lost-in-space "
                          "with the tilt search (lost_max_tilt_deg > 0) needs at least 8 "
                          "(with 6 it identified random detections: docs/identify.md)")


def index_cache_key(params: IndexParams, catalogue_digest: str) -> str:
    """Key of a cached index: version, parameters and catalogue digest."""
    text = json.dumps({"version": INDEX_VERSION, "params": asdict(params),
                       "catalogue": catalogue_digest}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def get_index(cfg: IdentifyConfig, cat, cat_path: Path, cache_root: Path, log):
    """The configured index, or the cached one for this catalogue, or one built and cached;
    InputError when a prebuilt index was built from another catalogue."""
    if cfg.index_path:
        index = load_index(cfg.index_path)
        ids = cat.column("id")
        if len(index.ids) and len(index.ids) == len(ids) and not np.array_equal(
                index.ids.astype(object), ids):
            raise InputError(cfg.index_path, "triad index built from another catalogue")
        return index
    from pipeline.run.store import resource_digest

    digest = resource_digest(cat_path)
    params = cfg.index_params()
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
    version = 11  # bump when matches.csv or identify.json change meaning or numbers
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
        opts = cfg.options()
        camera = camera_of(ctx)
        K = intrinsics_of(camera)
        W, H = int(camera.width), int(camera.height)
        det = detections_of(ctx, camera, K)
        prior = require_prior(ctx)
        radius = ctx.settings.body.radius_km
        C0 = np.asarray(prior.position_km, float)
        R0 = np.asarray(prior.cam_from_world_rotation, float)
        mode = frame_mode(opts, K, width=W, prior_C=C0, position_sigma_km=prior.position_sigma_km,
                          attitude_sigma_deg=prior.attitude_sigma_deg, radius_km=radius)
        check_settings(cfg, mode)
        cat = load_catalogue(ctx.resources["catalogue"])
        index = None
        if mode == "lost" and len(det) >= cfg.min_inliers:
            index = get_index(cfg, cat, ctx.resources["catalogue"], ctx.out.parents[2], ctx.log)
        fr = identify_frame(det.uv, det.diameter_px, cat, K, width=W, height=H, prior_R=R0,
                            prior_C=C0, position_sigma_km=prior.position_sigma_km,
                            attitude_sigma_deg=prior.attitude_sigma_deg, mode=mode,
                            options=opts, index=index, radius_km=radius)
        if fr:
            pairs = fr.result.pairs
            write_matches(ctx.out / "matches.csv", pairs[:, 0],
                          cat.column("id")[fr.rows[pairs[:, 1]]], fr.result.inlier,
                          {"u_ideal_px": det.uv[pairs[:, 0], 0],
                           "v_ideal_px": det.uv[pairs[:, 0], 1], "residual_px": fr.residual_px})
        else:
            write_matches(ctx.out / "matches.csv", np.zeros(0, int), np.zeros(0, object),
                          np.zeros(0, bool))
        summary = {"mode": mode, "n_detected": len(det), "n_catalogue_near": fr.n_catalogue_near,
                   "inlier_px": opts.match.inlier_px, "gate_rel": opts.match.gate_rel,
                   "config": plain_config(cfg), **fr.outcome()}
        (ctx.out / "identify.json").write_text(json.dumps(summary, indent=2, default=float))
        if cfg.debug_picture:
            _debug_picture(ctx, camera, det, fr, K, R0, C0)
        return None if fr else Outcome.no_fix(f"identify: {fr.reason}")


def _debug_picture(ctx, camera, det, fr: FrameIdentification, K, R0, C0) -> None:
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
    pose = fr.result.pose if fr else None
    pairs = fr.result.pairs if fr else None
    xyz = fr.xyz_km
    R, C = (pose.R, pose.center_km) if pose is not None else (R0, C0)
    idx, _, _ = predict_catalogue(xyz, fr.diameter_km, K, R, C, width=W, height=H)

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
