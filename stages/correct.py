"""Stage ``correct``: interior orientation, distortion removal, masks, photometry, contrast.

Reads the raw image and its sidecar; writes into its stage directory

* ``corrected.tif``: float32, the image resampled onto an ideal distortion-free pinhole grid
  (the camera's own fx, fy, cx, cy), photometrically normalised to a reference geometry and
  contrast-normalised (0 where invalid);
* ``mask.tif``: uint8, 1 where the corrected image is valid;
* ``mapping.npz`` (no pickle: ``numpy.load(..., allow_pickle=False)``): ``grid_u, grid_v,
  raw_u, raw_v``, the raw (u, v) of corrected pixels on a grid
  (:func:`pipeline.correct.correction.grid_corrected_to_raw` takes points back to the raw image);
* ``mapping.json``: the corrected camera, the fiducial fit with its residuals, the Sun's
  azimuth and elevation in the corrected image, the GSD, the photometric model;
* ``debug.png``: raw | corrected side by side, fiducials and masked areas marked.

Science lives in :mod:`pipeline.correct.correction` (and :mod:`pipeline.correct.correction_kornia`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from pipeline.core.config import plain_config
from pipeline.core.errors import ConfigError, InputError
from pipeline.correct import correction as corr
from pipeline.run.stage import Stage, StageContext

#: Peak memory of a run per megapixel of the image, GB (measured: 1.46 GB at 4.1 Mpx, 4.67 GB
#: at 16.4 Mpx, the sample frame upsampled 2x and 4x; docs/correct.md, "Known limits").
GB_PER_MPX = 0.27

#: Nominal fiducial layout of the Apollo 15 Metric camera SML scans (see scripts/).
APOLLO_LAYOUT = "data/correct/apollo15_metric_fiducials.json"


@dataclass(frozen=True)
class CorrectConfig:
    """Options of stage ``correct`` (section ``correct`` of the configuration)."""

    backend: Literal["opencv", "kornia"] = "opencv"
    device: Literal["auto", "cpu", "cuda"] = "auto"
    interior: Literal["auto", "fiducials", "none"] = "auto"
    fiducial_layout: str = APOLLO_LAYOUT
    fiducial_search_px: float = 12.0
    max_fiducial_rms_px: float = 1.5
    undistort: bool = True
    interpolation: Literal["linear", "cubic"] = "linear"
    border_px: float = 4.0
    mark_margin_px: int = 2
    photometry: Literal["lunar_lambert", "lommel_seeliger", "hapke", "none"] = "lunar_lambert"
    hapke_band_nm: int = 604
    reference_angles_deg: tuple[float, float, float] = (30.0, 0.0, 30.0)
    contrast: Literal["local", "clahe", "global", "none"] = "local"
    contrast_sigma_px: float = 32.0
    clahe_clip: float = 2.0
    mapping_step_px: int = 8
    max_attitude_sigma_deg: float = 10.0
    max_megapixels: float = 64.0  # larger images are refused before any work (memory)

    #: the interval each number must lie in (pipeline.core.config: checked when loaded)
    RANGES: ClassVar[dict[str, str]] = {
        "fiducial_search_px": "(0, inf)", "max_fiducial_rms_px": "(0, inf]",
        "border_px": "[0, inf)", "mark_margin_px": "[0, inf)", "hapke_band_nm": "(0, inf)",
        "reference_angles_deg": "[0, 180]", "contrast_sigma_px": "(0, inf)",
        "clahe_clip": "(0, inf)", "mapping_step_px": "[1, inf)",
        "max_attitude_sigma_deg": "[0, inf]", "max_megapixels": "(0, inf]"}


def _read_layout(name: str) -> tuple[list, float]:
    """The marks of a fiducial layout file and the scan's width, mm; InputError naming it."""
    from pipeline.core.config import resolve_resource

    path = resolve_resource(name)
    try:
        doc = json.loads(Path(path).read_text())
        marks, scan_mm = doc["marks"], float(doc["scan_pitch_mm"]) * float(doc["scan_size_px"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(path, f"unreadable fiducial layout ({exc})") from None
    if len(marks) < 3:
        raise InputError(path, "a fiducial layout needs 3 marks or more")
    return marks, scan_mm


class Correct(Stage):
    """Geometric and photometric correction of the raw image."""

    name = "correct"
    version = 1
    needs = ()
    Config = CorrectConfig
    uses = ("image", "meta")

    @classmethod
    def preflight(cls, config: CorrectConfig, sidecar) -> None:
        """The image within ``max_megapixels``, the fiducial layout readable, the kornia
        backend installed and its device present, the Hapke band tabulated."""
        w, h = int(sidecar.camera["width"]), int(sidecar.camera["height"])
        mpx = w * h / 1e6
        if mpx > config.max_megapixels:
            raise InputError(sidecar.path, f"the image is {w} x {h} px ({mpx:.0f} Mpx), over "
                             f"correct.max_megapixels ({config.max_megapixels:g}): the "
                             f"pipeline needs about {GB_PER_MPX:g} GB per Mpx (here "
                             f"{GB_PER_MPX * mpx:.0f} GB); reduce the image (gdal_translate "
                             "-outsize, ISIS reduce) and make its sidecar for that size "
                             "(import-isis --image), or raise the limit")
        if config.interior != "none":
            _read_layout(config.fiducial_layout)
        if config.photometry == "hapke":
            from pipeline.correct import photometry

            try:
                photometry.wac_hapke_params(band_nm=config.hapke_band_nm)
            except InputError as exc:
                raise ConfigError(None, f"correct.hapke_band_nm: {exc}") from None
        if config.backend != "kornia":
            return
        from pipeline.correct import correction_kornia as ck

        if not ck.available():
            raise ConfigError(None, "correct.backend=kornia needs torch and kornia "
                              "(pip install selenofix[gpu])")
        if config.contrast == "clahe" or config.interpolation != "linear":
            raise ConfigError(None, "correct.backend=kornia supports contrast "
                              "local/global/none and linear interpolation")
        if config.device == "cuda" and not ck.cuda_available():
            raise ConfigError(None, "correct.device=cuda, but torch finds no CUDA device "
                              "here; use auto (CUDA when present) or cpu")

    def run(self, ctx: StageContext):
        from pipeline.geometry.camera import Pose, camera_from_sidecar, ground_sample_distance_km
        from pipeline.io.imageio import read_image, write_png, write_tiff

        cfg: CorrectConfig = ctx.config
        raw, profile = read_image(ctx.image_path)
        # (its size is the camera's: pipeline.run.runner.prepare_image checks before any output)
        cam = camera_from_sidecar(ctx.sidecar.camera, path=ctx.meta_path)
        h, w = raw.shape
        report: dict = {"schema": "selenofix.correct/1", "image_id": ctx.image_id,
                        "warnings": []}

        # -- interior orientation from fiducial marks
        fit, marks, fid_meas = None, np.zeros_like(raw, bool), None
        layout = self._layout(cfg, cam, ctx)
        if layout is not None:
            polys, nominal = layout
            fid_meas, marks = corr.find_fiducials(raw, polys, search_px=cfg.fiducial_search_px)
            fit = corr.fit_fiducial_affine(fid_meas, nominal)
            if not fit:
                report["warnings"].append(f"fiducials: {fit.message}; nominal orientation kept")
            elif np.isfinite(fit.rms_px) and fit.rms_px > cfg.max_fiducial_rms_px:
                report["warnings"].append(
                    f"fiducial residual rms {fit.rms_px:.2f} px > {cfg.max_fiducial_rms_px} "
                    f"px; nominal orientation kept")
                fit.success = False
            report["fiducials"] = {"measured_px": _nan_list(fid_meas),
                                   "nominal_px": nominal.tolist(), "fit": fit.to_dict()}
        extra_marks = ctx.sidecar.extra.get("fiducials_px")
        if extra_marks:  # simulated frames: bright crosses at known places, masked only
            arm = max(3, w // 100)
            marks |= corr.disc_mask(raw.shape, np.asarray(extra_marks, float), arm + 1.5)
        reseaux = ctx.sidecar.camera.get("reseau_px")
        if reseaux:
            marks |= corr.disc_mask(raw.shape, np.asarray(reseaux, float),
                                    float(ctx.sidecar.camera.get("reseau_radius_px", 3.0)))

        # -- geometric maps (corrected ideal pinhole -> raw)
        a = fit.raw_from_nominal if fit else None
        project = _reusing_projection(cam, ctx.sidecar.camera, (h, w)) if cfg.undistort \
            else None
        map_u, map_v = corr.correction_maps((h, w), fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
                                            project=project, raw_from_nominal=a)
        bits = int(profile.get("bits", 8))
        saturation = float(2**bits - 1) if np.issubdtype(np.dtype(profile.get("dtype", "uint8")),
                                                         np.integer) else None
        valid = corr.validity_mask(raw, map_u, map_v, raw_invalid=marks,
                                   border_px=cfg.border_px, saturation=saturation,
                                   dilate_px=cfg.mark_margin_px)
        saturated = 0.0 if saturation is None else float(np.mean(raw >= saturation))
        if saturated > 0.5:
            report["warnings"].append(f"{100 * saturated:.0f} % of the raw pixels are "
                                      f"saturated (DN {saturation:g})")

        # -- photometric geometry from the prior pose and the Sun
        prior = ctx.sidecar.prior
        pose = Pose(np.asarray(prior.cam_from_world_rotation),
                    -np.asarray(prior.cam_from_world_rotation) @ np.asarray(prior.position_km))
        radius = ctx.settings.body.radius_km
        # a lost camera whose attitude is unknown: the pose cannot say where each pixel looks,
        # so no photometric angles and no Sun direction in the image (detect finds it)
        attitude_known = prior.attitude_sigma_deg <= cfg.max_attitude_sigma_deg
        if not attitude_known:
            report["warnings"].append(
                f"attitude unknown (prior sigma {prior.attitude_sigma_deg:g} deg > "
                f"{cfg.max_attitude_sigma_deg:g}): no photometric angle correction")
        inc = emi = None
        factor = None
        if attitude_known:
            inc, emi, pha = corr.view_angles((h, w), fx=cam.fx, fy=cam.fy, cx=cam.cx,
                                             cy=cam.cy, rotation=pose.R,
                                             center_km=pose.center_km,
                                             sun_direction=ctx.sidecar.sun_direction,
                                             radius_km=radius)
        if cfg.photometry != "none" and attitude_known:
            from pipeline.correct import photometry

            hp = photometry.wac_hapke_params(band_nm=cfg.hapke_band_nm) \
                if cfg.photometry == "hapke" else None
            ri, re, rg = cfg.reference_angles_deg
            factor = photometry.normalization_factor(
                np.cos(np.radians(inc)), np.cos(np.radians(emi)), pha, model=cfg.photometry,
                ref_incidence_deg=ri, ref_emission_deg=re, ref_phase_deg=rg, hapke_params=hp)
            factor = np.where((np.cos(np.radians(inc)) > 0.05) & (np.cos(np.radians(emi)) > 0.05),
                              factor, np.nan).astype(np.float32)

        # -- resample, scale, normalise
        if cfg.backend == "kornia":
            from pipeline.correct import correction_kornia as ck

            geo_valid = valid & (np.isfinite(factor) if factor is not None else True)
            resampled, normed = ck.correct_batch(raw, map_u, map_v, factor=factor,
                                                 valid=geo_valid, contrast=cfg.contrast,
                                                 sigma_px=cfg.contrast_sigma_px,
                                                 device=cfg.device)
            resampled, normed = resampled[0], normed[0]
        else:
            resampled = corr.remap_image(raw, map_u, map_v, interpolation=cfg.interpolation)
            if factor is not None:
                resampled = resampled * factor
            normed = corr.contrast_normalise(resampled, valid, method=cfg.contrast,
                                             sigma_px=cfg.contrast_sigma_px,
                                             clip_limit=cfg.clahe_clip)
        valid &= np.isfinite(resampled)
        normed = np.where(valid, normed, 0.0).astype(np.float32)
        if valid.mean() < 0.05:
            report["warnings"].append(f"only {100 * valid.mean():.1f} % of the image is valid")

        # -- the Sun in the corrected image, the GSD
        from pipeline.detect.crater_detection import sun_direction_in_image
        from pipeline.geometry.camera import (
            FrameCamera,
            intersect_sphere,
            project_world,
            rays_world,
        )

        ideal = FrameCamera(w, h, cam.fx, cam.fy, cam.cx, cam.cy)
        o, d = rays_world(ideal, pose, np.array([[cam.cx, cam.cy]]))
        ground = intersect_sphere(o, d, radius_km=radius)[0]
        if not attitude_known:
            # at the sub-camera point: the Sun's elevation, the GSD of a nadir view
            up = pose.center_km / np.linalg.norm(pose.center_km)
            el = float(np.degrees(np.arcsin(np.clip(ctx.sidecar.sun_direction @ up, -1, 1))))
            az, gsd = float("nan"), float((np.linalg.norm(pose.center_km) - radius) / cam.fx)
        elif np.all(np.isfinite(ground)):
            az, el = sun_direction_in_image(lambda X: project_world(ideal, pose, X)[0], ground,
                                            ctx.sidecar.sun_direction)
            gsd = ground_sample_distance_km(ideal, pose, radius_km=radius)
        else:
            az, el, gsd = float("nan"), float("nan"), float("nan")
            report["warnings"].append("the image centre's ray misses the Moon (prior pose)")

        # -- write
        out = ctx.out
        write_tiff(out / "corrected.tif", normed)
        write_tiff(out / "mask.tif", valid.astype(np.uint8))
        grid = corr.mapping_grid(map_u, map_v, step_px=cfg.mapping_step_px)
        np.savez_compressed(out / "mapping.npz", **grid)
        dmax = float(np.max(np.hypot(map_u - (np.arange(w) + 0.5)[None],
                                     map_v - (np.arange(h) + 0.5)[:, None])))
        report.update({
            "corrected_camera": ideal.to_dict(),
            "raw_camera": cam.to_dict(),
            "max_displacement_px": dmax,
            "valid_fraction": float(valid.mean()), "saturated_fraction": saturated,
            "sun_azimuth_deg": az, "sun_elevation_deg": el, "gsd_km": gsd,
            "attitude_known": bool(attitude_known),
            "incidence_deg_centre": None if inc is None else float(inc[h // 2, w // 2]),
            "emission_deg_centre": None if emi is None else float(emi[h // 2, w // 2]),
            "photometry": cfg.photometry, "contrast": cfg.contrast, "backend": cfg.backend,
            "config": plain_config(ctx.config),
        })
        (out / "mapping.json").write_text(json.dumps(_jsonable(report), indent=1) + "\n")
        write_png(out / "debug.png", _debug_picture(raw, normed, valid, fid_meas))
        for wmsg in report["warnings"]:
            ctx.log.warning("%s: correct: %s", ctx.image_id, wmsg)
        if fit is not None and fit:
            ctx.log.info("%s: fiducial affine from %d marks, rms %.3f px", ctx.image_id,
                         fit.n_used, fit.rms_px)
        return None

    @staticmethod
    def _layout(cfg: CorrectConfig, cam, ctx):
        """Expected fiducial polygons and nominal points (raw px), or None."""
        if cfg.interior == "none":
            return None
        is_apollo = type(cam).__name__ == "ApolloMetricCamera"
        src = (ctx.sidecar.camera.get("interior_orientation") or {}).get("source") or {}
        alpha = src.get("alpha_cube") or {}
        full = (not alpha) or (float(alpha.get("AlphaStartingSample", 0.5)) <= 1.0
                               and float(alpha.get("AlphaEndingSample", 0)) >=
                               float(alpha.get("AlphaSamples", 1)))
        if cfg.interior == "auto" and not (is_apollo and full and cam.width == cam.height):
            return None
        marks, scan_mm = _read_layout(cfg.fiducial_layout)
        pitch = scan_mm / cam.width
        ctr = np.array([cam.width / 2.0, cam.height / 2.0])
        polys = [np.asarray(m["polygon_mm"], float) / pitch + ctr for m in marks]
        nominal = np.array([corr._polygon_centroid(p) for p in polys])
        return polys, nominal


#: the last camera's projection of the corrected grid: (key, nominal px (H W, 2)); a batch
#: worker or a multi-image run of one camera computes it once (0.45 s per 1 Mpx Apollo frame)
_LAST_PROJECTION: list = []


def _reusing_projection(cam, camera_dict: dict, shape: tuple[int, int]):
    """``cam.project`` for :func:`pipeline.correct.correction.correction_maps`, whose rays depend only
    on the camera block and the image size: the result for the same block and size is
    reused (the same array, so the maps are bit-identical)."""
    key = (json.dumps(camera_dict, sort_keys=True, default=str), tuple(shape))

    def project(rays):
        if _LAST_PROJECTION and _LAST_PROJECTION[0][0] == key:
            return _LAST_PROJECTION[0][1]
        nominal = np.asarray(cam.project(rays), dtype=np.float64)
        nominal.setflags(write=False)  # shared: no caller may change it
        _LAST_PROJECTION[:] = [(key, nominal)]
        return nominal

    return project


def _nan_list(a):
    return [[None if not math.isfinite(x) else float(x) for x in row] for row in np.asarray(a)]


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _debug_picture(raw, normed, valid, fid_meas):
    """Raw (left) and corrected (right), 8 bit RGB; invalid pixels tinted red."""
    import cv2

    from pipeline.io.imageio import stretch_u8

    left = cv2.cvtColor(stretch_u8(raw), cv2.COLOR_GRAY2RGB)
    right = cv2.cvtColor(stretch_u8(normed, valid), cv2.COLOR_GRAY2RGB)
    right[~valid] = (right[~valid] * 0.4 + np.array([150, 0, 0])).astype(np.uint8)
    if fid_meas is not None:
        for u, v in np.asarray(fid_meas):
            if np.isfinite(u):
                cv2.drawMarker(left, (int(round(u - 0.5)), int(round(v - 0.5))), (0, 255, 0),
                               cv2.MARKER_CROSS, 15, 1)
    gap = np.full((raw.shape[0], 4, 3), 255, np.uint8)
    return np.concatenate([left, gap, right], axis=1)
