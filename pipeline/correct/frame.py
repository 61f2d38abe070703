"""One frame through the correction: interior orientation, masks, maps, photometry, contrast.

What stage ``correct`` computes, on arrays: :func:`correct_frame` takes the raw image, its
camera, the prior pose and the Sun and returns a :class:`CorrectedFrame` (the corrected image,
its validity mask, the corrected-to-raw maps, the fiducial fit and the viewing summary); the
stage reads and writes the files. How it corrects is one :class:`CorrectOptions`, which the
stage's configuration builds (``CorrectConfig.options()``: the defaults live there).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.core.config import R_MOON_KM
from pipeline.correct import correction as corr
from pipeline.geometry.camera import (
    FrameCamera,
    Pose,
    ground_sample_distance_km,
    intersect_sphere,
    project_world,
    rays_world,
    sun_direction_in_image,
)

__all__ = [
    "CorrectOptions",
    "CorrectedFrame",
    "correct_frame",
    "uses_fiducials",
    "fiducial_layout_px",
    "known_marks_mask",
    "saturation_dn",
    "reusing_projection",
    "clear_projection_cache",
    "debug_picture",
]

#: Cosine of the incidence and of the emission angle below which no photometric factor is
#: applied (grazing light or view: the models diverge there).
MIN_COSINE = 0.05


@dataclass(frozen=True)
class CorrectOptions:
    """How a frame is corrected: the numbers of section ``correct`` that the science uses.

    Built by stage ``correct``'s configuration (``CorrectConfig.options()``), which holds the
    defaults; see ``docs/correct.md`` for each.
    """

    backend: str                    # "opencv" or "kornia"
    device: str                     # kornia's: "auto", "cpu" or "cuda"
    fiducial_search_px: float       # half-width of each fiducial mark's search window, px
    max_fiducial_rms_px: float      # a worse fiducial fit keeps the nominal orientation
    undistort: bool
    interpolation: str              # "linear" or "cubic"
    border_px: float                # invalid border inside the raw image's edge, px
    mark_margin_px: int             # dilation of the masked marks, px
    photometry: str                 # "lunar_lambert", "lommel_seeliger", "hapke" or "none"
    hapke_band_nm: int
    reference_angles_deg: tuple[float, float, float]  # incidence, emission, phase
    contrast: str                   # "local", "clahe", "global" or "none"
    contrast_sigma_px: float
    clahe_clip: float
    max_attitude_sigma_deg: float   # a prior attitude sigma above it: attitude unknown


@dataclass
class CorrectedFrame:
    """The result of :func:`correct_frame`.

    Attributes
    ----------
    image : ndarray, shape (H, W), float32
        The corrected, photometrically and contrast-normalised image; 0 where invalid.
    valid : ndarray, shape (H, W), bool
        Where ``image`` holds data.
    map_u, map_v : ndarray, shape (H, W), float32
        Raw (u, v) of each corrected pixel's centre, px.
    camera : FrameCamera
        The corrected image's ideal pinhole (the raw camera's fx, fy, cx, cy).
    fit : FiducialFit or None
        The fiducial affine; None when the frame has no fiducial layout. Falsy when the fit
        failed or its RMS exceeded ``max_fiducial_rms_px`` (the nominal orientation is kept).
    fiducials : dict or None
        ``measured_px`` (NaN: not found), ``nominal_px`` and the fit, for the stage's record.
    fiducials_px : ndarray, shape (M, 2), or None
        The measured fiducial centres, raw px (NaN: not found).
    attitude_known : bool
        Whether the prior attitude sigma is at most ``max_attitude_sigma_deg``: if not, no
        photometric angles and no Sun direction in the image.
    incidence_deg, emission_deg : ndarray, shape (H, W), or None
        The photometric angles per pixel (None when the attitude is unknown).
    saturated_fraction : float
        Fraction of the raw pixels at the saturation level.
    sun_azimuth_deg, sun_elevation_deg : float
        The Sun's direction in the corrected image (``atan2(dv, du)``) and its elevation at
        the image centre's ground point; at the sub-camera point (azimuth NaN) when the
        attitude is unknown; NaN when the centre's ray misses the Moon.
    gsd_km : float
        Ground sample distance at the image centre, km per px (a nadir view's when the
        attitude is unknown).
    warnings : list of str
        What the correction could not do or found wrong, in the order found.
    """

    image: np.ndarray
    valid: np.ndarray
    map_u: np.ndarray
    map_v: np.ndarray
    camera: FrameCamera
    fit: corr.FiducialFit | None
    fiducials: dict | None
    fiducials_px: np.ndarray | None
    attitude_known: bool
    incidence_deg: np.ndarray | None
    emission_deg: np.ndarray | None
    saturated_fraction: float
    sun_azimuth_deg: float
    sun_elevation_deg: float
    gsd_km: float
    warnings: list[str] = field(default_factory=list)

    @property
    def max_displacement_px(self) -> float:
        """Largest distance between a corrected pixel's centre and its raw position, px."""
        h, w = self.map_u.shape
        return float(np.max(np.hypot(self.map_u - (np.arange(w) + 0.5)[None],
                                     self.map_v - (np.arange(h) + 0.5)[:, None])))

    def centre_angle_deg(self, angles: np.ndarray | None) -> float | None:
        """The value of a per-pixel angle map at the image centre pixel; None without one."""
        if angles is None:
            return None
        h, w = angles.shape
        return float(angles[h // 2, w // 2])


def uses_fiducials(interior: str, camera, camera_block: dict) -> bool:
    """Whether the frame's interior orientation is fitted to fiducial marks.

    Parameters
    ----------
    interior : {"auto", "fiducials", "none"}
        ``correct.interior``: ``"auto"`` fits them on a full, square Apollo Metric scan (an
        ISIS AlphaCube that covers the whole scan, or none).
    camera : Camera
        The raw camera (:func:`pipeline.geometry.camera.camera_from_sidecar`).
    camera_block : dict
        The sidecar's ``camera`` block (its ``interior_orientation.source.alpha_cube``).
    """
    if interior == "none":
        return False
    if interior != "auto":
        return True
    is_apollo = type(camera).__name__ == "ApolloMetricCamera"
    src = (camera_block.get("interior_orientation") or {}).get("source") or {}
    alpha = src.get("alpha_cube") or {}
    full = (not alpha) or (float(alpha.get("AlphaStartingSample", 0.5)) <= 1.0
                           and float(alpha.get("AlphaEndingSample", 0)) >=
                           float(alpha.get("AlphaSamples", 1)))
    return bool(is_apollo and full and camera.width == camera.height)


def fiducial_layout_px(polygons_mm: Sequence, scan_mm: float, *, width: int,
                       height: int) -> tuple[list[np.ndarray], np.ndarray]:
    """A fiducial layout's mark polygons and nominal centres in raw pixels.

    Parameters
    ----------
    polygons_mm : sequence of array_like, shape (K, 2)
        Each mark's outline, mm from the scan's centre (x right, y down).
    scan_mm : float
        The scan's width, mm; it spans the image's ``width`` pixels.
    width, height : int
        The image's size, px.

    Returns
    -------
    polygons_px : list of ndarray, shape (K, 2)
        The outlines, raw px.
    nominal_px : ndarray, shape (M, 2)
        Their area centroids, raw px.
    """
    pitch = scan_mm / width
    ctr = np.array([width / 2.0, height / 2.0])
    polys = [np.asarray(p, float) / pitch + ctr for p in polygons_mm]
    return polys, np.array([corr.polygon_centroid(p) for p in polys])


def known_marks_mask(shape: tuple[int, int], *, fiducials_px=None, reseau_px=None,
                     reseau_radius_px: float = 3.0) -> np.ndarray:
    """Pixels of marks the sidecar places: fiducial crosses of a simulated frame, reseaux.

    Parameters
    ----------
    shape : tuple of int
        (H, W) of the raw image.
    fiducials_px : array_like, shape (M, 2), optional
        Centres of bright crosses whose arms are ``max(3, W // 100)`` px.
    reseau_px : array_like, shape (N, 2), optional
        Centres of reseau marks of radius ``reseau_radius_px``.

    Returns
    -------
    ndarray, shape (H, W), bool
    """
    marks = np.zeros(shape, bool)
    if fiducials_px is not None and len(fiducials_px):
        arm = max(3, shape[1] // 100)
        marks |= corr.disc_mask(shape, np.asarray(fiducials_px, float), arm + 1.5)
    if reseau_px is not None and len(reseau_px):
        marks |= corr.disc_mask(shape, np.asarray(reseau_px, float), float(reseau_radius_px))
    return marks


def saturation_dn(dtype, bits: int) -> float | None:
    """The raw image's saturation level, DN: ``2**bits - 1`` for an integer image, else None."""
    return float(2**bits - 1) if np.issubdtype(np.dtype(dtype), np.integer) else None


#: the last camera's projection of the corrected grid: (key, nominal px (H W, 2)); a batch
#: worker or a multi-image run of one camera computes it once (0.45 s per 1 Mpx Apollo frame)
_LAST_PROJECTION: list = []


def reusing_projection(camera, camera_block: dict,
                       shape: tuple[int, int]) -> Callable[[np.ndarray], np.ndarray]:
    """``camera.project`` for :func:`pipeline.correct.correction.correction_maps`, cached.

    The rays of the corrected grid depend only on the camera block and the image size, so the
    projection for the same block and size is reused: the same read-only array, and maps that
    are bit-identical. One entry is kept (the last camera).
    """
    key = (json.dumps(camera_block, sort_keys=True, default=str), tuple(shape))

    def project(rays):
        if _LAST_PROJECTION and _LAST_PROJECTION[0][0] == key:
            return _LAST_PROJECTION[0][1]
        nominal = np.asarray(camera.project(rays), dtype=np.float64)
        nominal.setflags(write=False)  # shared: no caller may change it
        _LAST_PROJECTION[:] = [(key, nominal)]
        return nominal

    return project


def clear_projection_cache() -> None:
    """Forget the projection :func:`reusing_projection` keeps."""
    _LAST_PROJECTION.clear()


def _interior_orientation(raw, layout, *, options: CorrectOptions, warnings: list[str]):
    """(fit, record, measured px, marks mask) of the fiducials; the fit falsy if not trusted."""
    polys, nominal = layout
    measured, marks = corr.find_fiducials(raw, polys, search_px=options.fiducial_search_px)
    fit = corr.fit_fiducial_affine(measured, nominal)
    if not fit:
        warnings.append(f"fiducials: {fit.message}; nominal orientation kept")
    elif np.isfinite(fit.rms_px) and fit.rms_px > options.max_fiducial_rms_px:
        warnings.append(f"fiducial residual rms {fit.rms_px:.2f} px > "
                        f"{options.max_fiducial_rms_px} px; nominal orientation kept")
        fit.success = False
    record = {"measured_px": measured, "nominal_px": nominal.tolist(), "fit": fit.to_dict()}
    return fit, record, measured, marks


def _photometric_factor(inc, emi, pha, options: CorrectOptions) -> np.ndarray | None:
    """Per-pixel factor to the reference geometry (NaN at grazing angles); None if off."""
    if options.photometry == "none":
        return None
    from pipeline.correct import photometry

    hp = photometry.wac_hapke_params(band_nm=options.hapke_band_nm) \
        if options.photometry == "hapke" else None
    ri, re, rg = options.reference_angles_deg
    mu0, mu = np.cos(np.radians(inc)), np.cos(np.radians(emi))
    factor = photometry.normalization_factor(
        mu0, mu, pha, model=options.photometry, ref_incidence_deg=ri, ref_emission_deg=re,
        ref_phase_deg=rg, hapke_params=hp)
    return np.where((mu0 > MIN_COSINE) & (mu > MIN_COSINE), factor, np.nan).astype(np.float32)


def _resample(raw, map_u, map_v, valid, factor, options: CorrectOptions):
    """(resampled, normalised) images by the configured backend."""
    if options.backend == "kornia":
        from pipeline.correct import correction_kornia as ck

        geo_valid = valid & (np.isfinite(factor) if factor is not None else True)
        resampled, normed = ck.correct_batch(raw, map_u, map_v, factor=factor, valid=geo_valid,
                                             contrast=options.contrast,
                                             sigma_px=options.contrast_sigma_px,
                                             device=options.device)
        return resampled[0], normed[0]
    resampled = corr.remap_image(raw, map_u, map_v, interpolation=options.interpolation)
    if factor is not None:
        resampled = resampled * factor
    normed = corr.contrast_normalise(resampled, valid, method=options.contrast,
                                     sigma_px=options.contrast_sigma_px,
                                     clip_limit=options.clahe_clip)
    return resampled, normed


def _sun_and_gsd(ideal: FrameCamera, pose: Pose, sun_direction, *, attitude_known: bool,
                 radius_km: float, warnings: list[str]) -> tuple[float, float, float]:
    """(Sun azimuth, Sun elevation, GSD) of the corrected image; see :class:`CorrectedFrame`."""
    o, d = rays_world(ideal, pose, np.array([[ideal.cx, ideal.cy]]))
    ground = intersect_sphere(o, d, radius_km=radius_km)[0]
    if not attitude_known:
        # at the sub-camera point: the Sun's elevation, the GSD of a nadir view
        up = pose.center_km / np.linalg.norm(pose.center_km)
        el = float(np.degrees(np.arcsin(np.clip(sun_direction @ up, -1, 1))))
        return float("nan"), el, float((np.linalg.norm(pose.center_km) - radius_km) / ideal.fx)
    if np.all(np.isfinite(ground)):
        az, el = sun_direction_in_image(lambda X: project_world(ideal, pose, X)[0], ground,
                                        sun_direction)
        return az, el, ground_sample_distance_km(ideal, pose, radius_km=radius_km)
    warnings.append("the image centre's ray misses the Moon (prior pose)")
    return float("nan"), float("nan"), float("nan")


def correct_frame(raw: np.ndarray, camera, *, pose: Pose, sun_direction,
                  attitude_sigma_deg: float, options: CorrectOptions,
                  radius_km: float = R_MOON_KM, layout=None, known_marks=None,
                  saturation: float | None = None, camera_block: dict | None = None,
                  ) -> CorrectedFrame:
    """Correct one raw frame onto the ideal pinhole grid of its camera.

    Parameters
    ----------
    raw : ndarray, shape (H, W)
        The raw image, DN.
    camera : Camera
        Its camera (:func:`pipeline.geometry.camera.camera_from_sidecar`), of size (W, H).
    pose : Pose
        The prior pose (ME, km).
    sun_direction : array_like, shape (3,)
        Unit vector from the Moon's centre towards the Sun (ME).
    attitude_sigma_deg : float
        The prior's attitude sigma, deg (over ``max_attitude_sigma_deg``: attitude unknown).
    options : CorrectOptions
    radius_km : float, optional
        The Moon sphere's radius, km (``body.radius_km``).
    layout : tuple (list of ndarray (K, 2), ndarray (M, 2)), optional
        Fiducial polygons and nominal centres, raw px (:func:`fiducial_layout_px`); None: the
        nominal interior orientation.
    known_marks : ndarray, shape (H, W), bool, optional
        Raw pixels to mask besides the fiducials found (:func:`known_marks_mask`).
    saturation : float, optional
        Saturation level of the raw image, DN (:func:`saturation_dn`); None: none.
    camera_block : dict, optional
        The sidecar's camera block: when given, the corrected grid's projection is cached
        for the next frame of the same block and size (:func:`reusing_projection`).

    Returns
    -------
    CorrectedFrame
    """
    h, w = raw.shape
    warnings: list[str] = []
    fit, fiducials, measured, marks = None, None, None, np.zeros_like(raw, bool)
    if layout is not None:
        fit, fiducials, measured, marks = _interior_orientation(raw, layout, options=options,
                                                                warnings=warnings)
    if known_marks is not None:
        marks |= known_marks

    # geometric maps (corrected ideal pinhole -> raw)
    project = None
    if options.undistort:
        project = camera.project if camera_block is None else \
            reusing_projection(camera, camera_block, (h, w))
    map_u, map_v = corr.correction_maps((h, w), fx=camera.fx, fy=camera.fy, cx=camera.cx,
                                        cy=camera.cy, project=project,
                                        raw_from_nominal=fit.raw_from_nominal if fit else None)
    valid = corr.validity_mask(raw, map_u, map_v, raw_invalid=marks, border_px=options.border_px,
                               saturation=saturation, dilate_px=options.mark_margin_px)
    saturated = 0.0 if saturation is None else float(np.mean(raw >= saturation))
    if saturated > 0.5:
        warnings.append(f"{100 * saturated:.0f} % of the raw pixels are saturated "
                        f"(DN {saturation:g})")

    # photometric geometry from the prior pose and the Sun; a lost camera (attitude unknown)
    # cannot say where each pixel looks: no angles, and detect finds the Sun in the image
    attitude_known = attitude_sigma_deg <= options.max_attitude_sigma_deg
    if not attitude_known:
        warnings.append(f"attitude unknown (prior sigma {attitude_sigma_deg:g} deg > "
                        f"{options.max_attitude_sigma_deg:g}): no photometric angle correction")
    inc = emi = factor = None
    if attitude_known:
        inc, emi, pha = corr.view_angles((h, w), fx=camera.fx, fy=camera.fy, cx=camera.cx,
                                         cy=camera.cy, rotation=pose.R,
                                         center_km=pose.center_km, sun_direction=sun_direction,
                                         radius_km=radius_km)
        factor = _photometric_factor(inc, emi, pha, options)

    resampled, normed = _resample(raw, map_u, map_v, valid, factor, options)
    valid &= np.isfinite(resampled)
    normed = np.where(valid, normed, 0.0).astype(np.float32)
    if valid.mean() < 0.05:
        warnings.append(f"only {100 * valid.mean():.1f} % of the image is valid")

    ideal = FrameCamera(w, h, camera.fx, camera.fy, camera.cx, camera.cy)
    az, el, gsd = _sun_and_gsd(ideal, pose, np.asarray(sun_direction),
                               attitude_known=attitude_known, radius_km=radius_km,
                               warnings=warnings)
    return CorrectedFrame(image=normed, valid=valid, map_u=map_u, map_v=map_v, camera=ideal,
                          fit=fit, fiducials=fiducials, fiducials_px=measured,
                          attitude_known=bool(attitude_known), incidence_deg=inc,
                          emission_deg=emi, saturated_fraction=saturated, sun_azimuth_deg=az,
                          sun_elevation_deg=el, gsd_km=gsd, warnings=warnings)


def debug_picture(raw: np.ndarray, corrected: np.ndarray, valid: np.ndarray,
                  fiducials_px=None) -> np.ndarray:
    """Raw (left) and corrected (right) side by side, 8 bit RGB; invalid pixels tinted red.

    Parameters
    ----------
    raw, corrected : ndarray, shape (H, W)
    valid : ndarray, shape (H, W), bool
        Where ``corrected`` holds data.
    fiducials_px : array_like, shape (M, 2), optional
        Measured fiducial centres, raw px (NaN: not found), marked by green crosses.

    Returns
    -------
    ndarray, shape (H, 2 W + 4, 3), uint8
    """
    import cv2

    from pipeline.io.imageio import stretch_u8

    left = cv2.cvtColor(stretch_u8(raw), cv2.COLOR_GRAY2RGB)
    right = cv2.cvtColor(stretch_u8(corrected, valid), cv2.COLOR_GRAY2RGB)
    right[~valid] = (right[~valid] * 0.4 + np.array([150, 0, 0])).astype(np.uint8)
    if fiducials_px is not None:
        for u, v in np.asarray(fiducials_px):
            if np.isfinite(u):
                cv2.drawMarker(left, (int(round(u - 0.5)), int(round(v - 0.5))), (0, 255, 0),
                               cv2.MARKER_CROSS, 15, 1)
    gap = np.full((raw.shape[0], 4, 3), 255, np.uint8)
    return np.concatenate([left, gap, right], axis=1)
