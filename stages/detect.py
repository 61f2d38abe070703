"""Stage ``detect``: craters under a known Sun, found in the corrected image.

Reads stage ``correct``'s ``corrected.tif``, ``mask.tif``, ``mapping.npz`` and
``mapping.json`` (the Sun's azimuth and elevation in the corrected image); writes

* ``craters.csv``: ``u_px, v_px, a_px, b_px, angle_deg, diameter_px, diameter_km,
  confidence`` (then ``u_corr_px, v_corr_px, ncc, rim_agreement``), centres and ellipses in
  the **raw** image's pixel coordinates (mapped back through the correction), one row per
  crater, best first;
* ``detect.json``: counts, the Sun used, warnings, timings;
* ``overlay.png``: the raw image with the fitted rims.

An unusable image (blank, saturated, all-NaN, tiny, no crater-like pattern) gives an empty
``craters.csv`` and the stage ends ``no_fix`` with the reason. Science lives in
:mod:`pipeline.detect.crater_detection`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from pipeline.core.config import plain_config
from pipeline.core.errors import StageError
from pipeline.detect.crater_detection import (
    Craters,
    DetectOptions,
    detect_craters,
    estimate_sun_azimuth,
)
from pipeline.io.stagefiles import CRATER_COLUMNS, CRATER_EXTRA_COLUMNS, write_craters
from pipeline.run.stage import Outcome, Stage, StageContext


@dataclass(frozen=True)
class DetectConfig:
    """Options of stage ``detect`` (section ``detect`` of the configuration); the detector's
    defaults are those of :class:`pipeline.detect.crater_detection.DetectOptions`."""

    min_diameter_px: float = DetectOptions.min_diameter_px
    max_diameter_fraction: float = DetectOptions.max_diameter_fraction
    scales_per_octave: int = DetectOptions.scales_per_octave
    ncc_threshold: float = DetectOptions.ncc_threshold
    ncc_sigma: float = DetectOptions.ncc_sigma
    min_confidence: float = DetectOptions.min_confidence
    max_candidates: int = DetectOptions.max_candidates
    fit_ellipse: bool = DetectOptions.fit_ellipse
    n_rays: int = DetectOptions.n_rays
    max_craters: int = 0
    rectify: Literal["auto", "always", "never"] = "auto"
    rectify_min_tilt_deg: float = 5.0
    rectify_max_mpx: float = 4.0
    template_depth_ratios: tuple[float, ...] = DetectOptions.template_depth_ratios
    shallow_depth_ratios: tuple[float, ...] = DetectOptions.shallow_depth_ratios
    shallow_min_diameter_px: float = DetectOptions.shallow_min_diameter_px
    min_valid_fraction: float = DetectOptions.min_valid_fraction
    amplitude_ref: float = DetectOptions.amplitude_ref
    vote_min_diameter_px: float = DetectOptions.vote_min_diameter_px
    vote_threshold: float = DetectOptions.vote_threshold
    sun_azimuth: Literal["auto", "prior", "image"] = "auto"
    method: Literal["classic", "learned"] = "classic"

    #: the interval each number must lie in (pipeline.core.config: checked when loaded)
    RANGES: ClassVar[dict[str, str]] = {
        "min_diameter_px": "(0, inf)", "max_diameter_fraction": "(0, inf)",
        "scales_per_octave": "[1, inf)", "ncc_threshold": "[-1, 1]", "ncc_sigma": "[0, inf)",
        "min_confidence": "[0, 1]", "max_candidates": "[1, inf)", "n_rays": "[8, inf)",
        "max_craters": "[0, inf)", "rectify_min_tilt_deg": "[0, 90)",
        "rectify_max_mpx": "(0, inf)", "template_depth_ratios": "(0, 1]",
        "shallow_depth_ratios": "(0, 1]", "shallow_min_diameter_px": "[0, inf]",
        "min_valid_fraction": "[0, 1]", "amplitude_ref": "(0, inf)",
        "vote_min_diameter_px": "[0, inf]", "vote_threshold": "[0, inf]"}

    def options(self, *, shape: tuple[int, int]) -> DetectOptions:
        """The detector's options for a corrected image of ``shape`` (H, W): the largest
        diameter is ``max_diameter_fraction`` of its smaller side (also when detection runs
        on its nadir view, whose shape differs)."""
        return DetectOptions(
            min_diameter_px=self.min_diameter_px,
            max_diameter_px=self.max_diameter_fraction * min(shape),
            max_diameter_fraction=self.max_diameter_fraction,
            scales_per_octave=self.scales_per_octave, ncc_threshold=self.ncc_threshold,
            ncc_sigma=self.ncc_sigma, min_confidence=self.min_confidence,
            max_candidates=self.max_candidates, fit_ellipse=self.fit_ellipse,
            n_rays=self.n_rays, template_depth_ratios=tuple(self.template_depth_ratios),
            shallow_depth_ratios=tuple(self.shallow_depth_ratios),
            shallow_min_diameter_px=self.shallow_min_diameter_px,
            min_valid_fraction=self.min_valid_fraction, amplitude_ref=self.amplitude_ref,
            vote_min_diameter_px=self.vote_min_diameter_px, vote_threshold=self.vote_threshold)


class Detect(Stage):
    """Crater detection in the corrected image; results in raw-image pixels."""

    name = "detect"
    version = 3  # bump when craters.csv or detect.json change meaning or numbers
    needs = ("correct",)
    Config = DetectConfig
    uses = ("image", "meta")

    def run(self, ctx: StageContext):
        from pipeline.io.imageio import read_image

        cfg: DetectConfig = ctx.config
        src = ctx.inputs["correct"]
        try:
            img, _ = read_image(src / "corrected.tif")
            mask, _ = read_image(src / "mask.tif")
            meta = json.loads((src / "mapping.json").read_text())
            with np.load(src / "mapping.npz", allow_pickle=False) as z:
                grid = {k: z[k] for k in z.files}
        except (OSError, ValueError, KeyError) as exc:
            raise StageError(f"{src}: unreadable output of stage correct ({exc})") from None
        valid = mask > 0
        az, el = meta.get("sun_azimuth_deg"), meta.get("sun_elevation_deg")
        sun_from = sun_source(cfg, meta)
        sun_info = {"sun_azimuth_source": sun_from, "sun_azimuth_prior_deg": az}
        t0 = time.perf_counter()
        if sun_from == "image":
            # no rectification (it needs the attitude); the Sun's elevation as stage correct
            # gives it (at the sub-camera point when the attitude is unknown), its azimuth
            # from the craters themselves
            # (diameters in km: the nadir GSD of correct when the attitude is unknown, as the
            # prior's rays go anywhere; else per crater from the prior pose)
            gsd = meta.get("gsd_km") if meta.get("attitude_known") is False else None
            view = {"image": img, "mask": valid, "H": None, "tilt_deg": None, "gsd_km": gsd}
            if cfg.method == "classic" and el is not None and math.isfinite(el) and el > 0:
                az, azs, scores = estimate_sun_azimuth(np.where(valid, img, np.nan),
                                                       sun_elevation_deg=el, mask=valid)
                sun_info.update(sun_azimuth_scores=[round(float(x), 4) for x in scores],
                                sun_azimuth_tried_deg=azs.tolist())
            view["sun_azimuth_deg"] = az
        else:
            view = _detection_view(img, valid, meta, cfg, ctx)
        if min(img.shape) < max(16, 2 * cfg.min_diameter_px):  # (the detector's own limit)
            craters = Craters.empty(f"image too small ({img.shape[1]} x {img.shape[0]} px) "
                                    f"for craters of {cfg.min_diameter_px:g} px and more")
        elif not valid.any():
            craters = Craters.empty(_no_valid_pixel(meta))
        elif cfg.method == "learned":  # (the network needs no Sun)
            craters = _learned_craters(view, cfg, img.shape)
        elif az is None or el is None or not math.isfinite(az):
            craters = Craters.empty("the Sun's direction in the image is unknown (prior pose)")
        elif el <= 0:
            craters = Craters.empty(f"the Sun is below the horizon ({el:.1f} deg)")
        else:
            dimg, dmask = view["image"], view["mask"]
            craters = detect_craters(
                np.where(dmask, dimg, np.nan), sun_azimuth_deg=view["sun_azimuth_deg"],
                sun_elevation_deg=el, mask=dmask, gsd_km=view["gsd_km"],
                options=cfg.options(shape=img.shape))
        t_detect = time.perf_counter() - t0
        if cfg.max_craters > 0 and len(craters) > cfg.max_craters:
            craters = craters.take(np.arange(cfg.max_craters))
        rows = _to_raw(craters, grid, meta, ctx, view)
        write_craters(ctx.out / "craters.csv", rows)
        from pipeline.io.imageio import write_png

        raw, _ = read_image(ctx.image_path)
        write_png(ctx.out / "overlay.png", _overlay(raw, rows, az))
        report = {"schema": "selenofix.detect/1", "image_id": ctx.image_id,
                  "n_detected": len(rows["u_px"]), "warnings": craters.warnings,
                  "stats": craters.stats, "sun_azimuth_deg": az, "sun_elevation_deg": el,
                  **sun_info,
                  "rectified": view["H"] is not None, "tilt_deg": view["tilt_deg"],
                  "detection_view_shape": list(view["image"].shape),
                  "detect_s": round(t_detect, 3), "config": plain_config(ctx.config)}
        (ctx.out / "detect.json").write_text(json.dumps(report, indent=1) + "\n")
        if len(rows["u_px"]) == 0:
            why = "; ".join(craters.warnings) or "nothing crater-like found"
            ctx.log.warning("%s: detect: %s", ctx.image_id, why)
            if not why.startswith("no craters detected"):
                why = f"no craters detected: {why}"
            return Outcome.no_fix(why)
        ctx.log.info("%s: %d craters detected in %.2f s", ctx.image_id, len(rows["u_px"]),
                     t_detect)
        return None


def _learned_craters(view: dict, cfg: DetectConfig, shape) -> Craters:
    """``method: learned``: :func:`pipeline.detect.learned.detect_craters_learned` on the
    detection view, over the classic detector's diameter range (its pyramid levels follow)."""
    from pipeline.detect.learned import detect_craters_learned

    img, m = view["image"], view["mask"]
    return detect_craters_learned(np.where(m, img, np.nan), mask=m,
                                  min_diameter_px=cfg.min_diameter_px,
                                  max_diameter_px=cfg.max_diameter_fraction * min(shape),
                                  gsd_km=view["gsd_km"])


def _no_valid_pixel(meta: dict) -> str:
    """Why no pixel of the corrected image is valid, from what stage ``correct`` recorded."""
    saturated = meta.get("saturated_fraction") or 0.0
    if saturated > 0.5:
        return f"image is saturated ({100 * saturated:.0f} % of the raw pixels at the maximum)"
    return "no valid pixel after stage correct (masked, saturated or outside the raw frame)"


def sun_source(cfg: DetectConfig, meta: dict) -> str:
    """Where the Sun's azimuth in the image comes from: ``"prior"`` (the prior pose, through
    stage ``correct``) or ``"image"``
    (:func:`pipeline.detect.crater_detection.estimate_sun_azimuth`; ``auto`` chooses it when
    ``correct`` had no azimuth to give: the attitude unknown, its ``max_attitude_sigma_deg``,
    or the image centre's ray off the Moon)."""
    if cfg.sun_azimuth not in ("auto", "prior", "image"):
        from pipeline.core.errors import ConfigError

        raise ConfigError(None, f"detect.sun_azimuth must be auto, prior or image, got "
                                f"{cfg.sun_azimuth!r}")
    if cfg.sun_azimuth == "auto":
        az = meta.get("sun_azimuth_deg")
        known = meta.get("attitude_known", True) and az is not None and math.isfinite(az)
        return "prior" if known else "image"
    return cfg.sun_azimuth


def _pose_and_camera(meta: dict, ctx: StageContext):
    from pipeline.geometry.camera import FrameCamera, Pose

    cam = meta.get("corrected_camera", {})
    prior = ctx.sidecar.prior
    R = np.asarray(prior.cam_from_world_rotation)
    pose = Pose(R, -R @ np.asarray(prior.position_km))
    ideal = FrameCamera(int(cam["width"]), int(cam["height"]), cam["fx"], cam["fy"], cam["cx"],
                        cam["cy"])
    return pose, ideal


def _detection_view(img, valid, meta: dict, cfg: DetectConfig, ctx: StageContext) -> dict:
    """The image detection runs on: the corrected one, or its nadir view when it is oblique."""
    from pipeline.detect.crater_detection import (
        nadir_homography,
        sun_direction_in_image,
        warp_homography,
    )
    from pipeline.geometry.camera import intersect_sphere, rays_world

    view = {"image": img, "mask": valid, "H": None, "tilt_deg": None,
            "sun_azimuth_deg": meta.get("sun_azimuth_deg"), "gsd_km": None}
    gsd = meta.get("gsd_km")
    if cfg.rectify == "never" or gsd is None or not math.isfinite(gsd):
        return view
    pose, ideal = _pose_and_camera(meta, ctx)
    o, d = rays_world(ideal, pose, np.array([[ideal.cx, ideal.cy]]))
    G = intersect_sphere(o, d, radius_km=ctx.settings.body.radius_km)[0]
    if not np.all(np.isfinite(G)):
        return view
    try:
        H, shape, Kv, Rv, tilt = nadir_homography(ideal.K, pose.R, pose.center_km, G,
                                                  shape=img.shape, gsd_km=gsd,
                                                  max_pixels=int(cfg.rectify_max_mpx * 1e6))
    except ValueError:
        return view
    view["tilt_deg"] = tilt
    if cfg.rectify == "auto" and tilt < cfg.rectify_min_tilt_deg:
        return view
    C = pose.center_km

    def project(X):
        Xc = (np.asarray(X) - C) @ Rv.T
        p = Xc @ Kv.T
        return p[:, :2] / p[:, 2:]

    az, _ = sun_direction_in_image(project, G, ctx.sidecar.sun_direction)
    wimg = warp_homography(np.where(valid, img, np.nan), H, shape)
    wmask = warp_homography(valid.astype(np.float32), H, shape, nearest=True, border_value=0)
    wmask = (wmask > 0.5) & np.isfinite(wimg)
    view.update(image=np.nan_to_num(wimg, nan=0.0), mask=wmask, H=H, sun_azimuth_deg=az,
                gsd_km=float((C - G) @ (G / np.linalg.norm(G)) / Kv[0, 0]))
    return view


def _to_raw(craters: Craters, grid: dict, meta: dict, ctx: StageContext, view: dict) -> dict:
    """Map centres and rim ellipses from the detection view to the raw image; km sizes."""
    import cv2

    from pipeline.correct.correction import grid_corrected_to_raw
    from pipeline.detect.crater_detection import apply_homography
    from pipeline.geometry.camera import intersect_sphere, rays_world

    n = len(craters)
    out = {c: np.zeros(0) for c in (*CRATER_COLUMNS, *CRATER_EXTRA_COLUMNS)}
    if n == 0:
        return out
    Hi = None if view["H"] is None else np.linalg.inv(view["H"])

    def to_corrected(uv):
        return uv if Hi is None else apply_homography(Hi, uv)

    uc_v, vc_v = craters.u_px, craters.v_px
    corr_c = to_corrected(np.c_[uc_v, vc_v])
    centre = grid_corrected_to_raw(corr_c, grid)
    # the rim ellipse: 24 points mapped to the raw image, ellipse refitted
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ang = np.radians(craters.angle_deg)[:, None]
    ex = craters.a_px[:, None] * np.cos(t)[None]
    ey = craters.b_px[:, None] * np.sin(t)[None]
    pu = uc_v[:, None] + ex * np.cos(ang) - ey * np.sin(ang)
    pv = vc_v[:, None] + ex * np.sin(ang) + ey * np.cos(ang)
    rim = grid_corrected_to_raw(to_corrected(np.c_[pu.ravel(), pv.ravel()]), grid)
    rim = rim.reshape(n, 24, 2)
    a = craters.a_px.copy()
    b = craters.b_px.copy()
    angle = craters.angle_deg.copy()
    for k in range(n):
        (_, _), (d1, d2), th = cv2.fitEllipse(rim[k].astype(np.float32))
        a[k], b[k] = max(d1, d2) / 2.0, min(d1, d2) / 2.0
        angle[k] = (th + (90.0 if d2 > d1 else 0.0)) % 180.0
    if view["gsd_km"] is not None:
        d_km = craters.diameter_px * view["gsd_km"]
    else:
        # the local GSD of the corrected image (prior pose, sphere)
        pose, ideal = _pose_and_camera(meta, ctx)
        uc, vc = corr_c[:, 0], corr_c[:, 1]
        pts = np.concatenate([np.c_[uc, vc], np.c_[uc + 1.0, vc], np.c_[uc, vc + 1.0]])
        o, d = rays_world(ideal, pose, pts)
        X = intersect_sphere(o, d, radius_km=ctx.settings.body.radius_km).reshape(3, n, 3)
        gsd = 0.5 * (np.linalg.norm(X[1] - X[0], axis=1) + np.linalg.norm(X[2] - X[0], axis=1))
        d_km = craters.diameter_px * gsd
    out.update(u_px=centre[:, 0], v_px=centre[:, 1], a_px=a, b_px=b, angle_deg=angle,
               diameter_px=a + b, diameter_km=d_km, confidence=craters.confidence,
               u_corr_px=corr_c[:, 0], v_corr_px=corr_c[:, 1],
               **{k: np.asarray(craters.extra.get(k, np.full(n, np.nan)), float)
                  for k in CRATER_EXTRA_COLUMNS[2:]})
    return out


def _overlay(raw, rows: dict, sun_az) -> np.ndarray:
    """Raw image with the rims (green; yellow below confidence 0.5) and the Sun's direction."""
    import cv2

    from pipeline.io.imageio import stretch_u8

    img = cv2.cvtColor(stretch_u8(raw), cv2.COLOR_GRAY2RGB)
    for i in range(len(rows["u_px"])):
        col = (0, 255, 0) if rows["confidence"][i] >= 0.5 else (255, 220, 0)
        c = (int(round((rows["u_px"][i] - 0.5) * 16)), int(round((rows["v_px"][i] - 0.5) * 16)))
        ax = (int(round(rows["a_px"][i] * 16)), int(round(rows["b_px"][i] * 16)))
        cv2.ellipse(img, c, ax, float(rows["angle_deg"][i]), 0, 360, col, 1, cv2.LINE_AA, 4)
    if sun_az is not None and math.isfinite(sun_az):
        h, w = raw.shape
        c = (w // 2, h // 2)
        L = min(h, w) // 10
        tip = (int(c[0] + L * math.cos(math.radians(sun_az))),
               int(c[1] + L * math.sin(math.radians(sun_az))))
        cv2.arrowedLine(img, c, tip, (255, 160, 0), 2, cv2.LINE_AA, tipLength=0.25)
    return img
