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

Science lives in :mod:`pipeline.correct.frame` (:func:`~pipeline.correct.frame.correct_frame`),
on :mod:`pipeline.correct.correction` and its kornia backend.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from pipeline.core.config import plain_config
from pipeline.core.errors import ConfigError, InputError
from pipeline.correct import frame as cf
from pipeline.correct.correction import mapping_grid
from pipeline.geometry.camera import Pose, camera_from_sidecar
from pipeline.io.imageio import read_image, write_png, write_tiff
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

    def options(self) -> cf.CorrectOptions:
        """The options of :func:`pipeline.correct.frame.correct_frame` this section sets."""
        names = {f.name for f in dataclasses.fields(cf.CorrectOptions)}
        return cf.CorrectOptions(**{k: v for k, v in vars(self).items() if k in names})


def _read_layout(name: str) -> tuple[list[np.ndarray], float]:
    """The mark outlines (mm, each (K, 2)) of a fiducial layout file and the scan's width, mm;
    InputError naming the file."""
    from pipeline.core.config import resolve_resource

    path = resolve_resource(name)
    try:
        doc = json.loads(Path(path).read_text())
        marks = [np.asarray(m["polygon_mm"], float).reshape(-1, 2) for m in doc["marks"]]
        scan_mm = float(doc["scan_pitch_mm"]) * float(doc["scan_size_px"])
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
        cfg: CorrectConfig = ctx.config
        raw, profile = read_image(ctx.image_path)
        # (its size is the camera's: pipeline.run.runner.prepare_image checks before any output)
        cam = camera_from_sidecar(ctx.sidecar.camera, path=ctx.meta_path)
        block, prior = ctx.sidecar.camera, ctx.sidecar.prior
        layout = None
        if cf.uses_fiducials(cfg.interior, cam, block):
            marks, scan_mm = _read_layout(cfg.fiducial_layout)
            layout = cf.fiducial_layout_px(marks, scan_mm, width=cam.width, height=cam.height)
        known = cf.known_marks_mask(raw.shape, fiducials_px=ctx.sidecar.extra.get("fiducials_px"),
                                    reseau_px=block.get("reseau_px"),
                                    reseau_radius_px=float(block.get("reseau_radius_px", 3.0)))
        rotation = np.asarray(prior.cam_from_world_rotation)
        res = cf.correct_frame(
            raw, cam, pose=Pose(rotation, -rotation @ np.asarray(prior.position_km)),
            sun_direction=ctx.sidecar.sun_direction,
            attitude_sigma_deg=prior.attitude_sigma_deg, options=cfg.options(),
            radius_km=ctx.settings.body.radius_km, layout=layout, known_marks=known,
            saturation=cf.saturation_dn(profile.get("dtype", "uint8"),
                                        int(profile.get("bits", 8))),
            camera_block=block)

        out = ctx.out
        write_tiff(out / "corrected.tif", res.image)
        write_tiff(out / "mask.tif", res.valid.astype(np.uint8))
        grid = mapping_grid(res.map_u, res.map_v, step_px=cfg.mapping_step_px)
        np.savez_compressed(out / "mapping.npz", **grid)
        report: dict = {"schema": "selenofix.correct/1", "image_id": ctx.image_id,
                        "warnings": res.warnings}
        if res.fiducials is not None:
            report["fiducials"] = res.fiducials
        report.update({
            "corrected_camera": res.camera.to_dict(), "raw_camera": cam.to_dict(),
            "max_displacement_px": res.max_displacement_px,
            "valid_fraction": float(res.valid.mean()),
            "saturated_fraction": res.saturated_fraction,
            "sun_azimuth_deg": res.sun_azimuth_deg, "sun_elevation_deg": res.sun_elevation_deg,
            "gsd_km": res.gsd_km, "attitude_known": res.attitude_known,
            "incidence_deg_centre": res.centre_angle_deg(res.incidence_deg),
            "emission_deg_centre": res.centre_angle_deg(res.emission_deg),
            "photometry": cfg.photometry, "contrast": cfg.contrast, "backend": cfg.backend,
            "config": plain_config(cfg),
        })
        (out / "mapping.json").write_text(json.dumps(_jsonable(report), indent=1) + "\n")
        write_png(out / "debug.png", cf.debug_picture(raw, res.image, res.valid,
                                                      res.fiducials_px))
        for wmsg in res.warnings:
            ctx.log.warning("%s: correct: %s", ctx.image_id, wmsg)
        if res.fit:
            ctx.log.info("%s: fiducial affine from %d marks, rms %.3f px", ctx.image_id,
                         res.fit.n_used, res.fit.rms_px)
        return None


def _jsonable(obj):
    """``obj`` with arrays as lists and non-finite floats as None (JSON has no NaN)."""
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
