"""One image's identification: the mode, the catalogue neighbourhood, the matches and their
residuals, from the detections, the prior and the catalogue (what stage ``identify`` runs).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.catalogue.catalogue import catalogue_near
from pipeline.geometry.camera import footprint_reach_km
from pipeline.geometry.selenography import R_MOON_KM
from pipeline.identify.identification import (
    Identification,
    choose_mode,
    identify_lost,
    identify_tracking,
)
from pipeline.identify.options import IdentifyOptions
from pipeline.resect.resection import project_points, rim_centre_offset_px

__all__ = ["FrameIdentification", "frame_mode", "identify_frame", "match_residuals_px"]


@dataclass
class FrameIdentification:
    """What :func:`identify_frame` found in one image; falsy without an identification.

    Attributes
    ----------
    mode : str
        ``"tracking"`` or ``"lost"``.
    result : Identification or None
        None when too few craters were detected to try.
    reason : str
        Why nothing was identified, when nothing was.
    rows : ndarray (M,) int
        Catalogue rows searched: ``result.pairs[:, 1]`` index them.
    xyz_km : ndarray (M, 3); diameter_km : ndarray (M,)
        Those craters' centres (ME km) and diameters.
    residual_px : ndarray (P,)
        Distance of each match's detection from its crater predicted at the pose (the
        rim-ellipse centre with ``rim_centre``), ideal px.
    n_catalogue_near : int
        Catalogue craters within the footprint's reach of the prior.
    """

    mode: str
    result: Identification | None
    reason: str
    rows: np.ndarray
    xyz_km: np.ndarray
    diameter_km: np.ndarray
    residual_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_catalogue_near: int = 0

    def __bool__(self) -> bool:
        return self.result is not None and bool(self.result)

    def outcome(self) -> dict:
        """The counts, timing and diagnostics of the result (``status`` ``"ok"``), or why
        there is none (``status`` ``"no_fix"`` and ``reason``): numbers and strings only."""
        res = self.result
        if not self:
            return {"status": "no_fix", "reason": self.reason,
                    "info": {} if res is None else res.info}
        return {"n_candidates": res.n_candidates, "n_matches": int(len(res.pairs)),
                "n_inliers": res.n_inliers, "time_s": res.time_s, "info": res.info,
                "status": "ok"}


def frame_mode(options: IdentifyOptions, K, *, width: int, prior_C, position_sigma_km: float,
               attitude_sigma_deg: float, radius_km: float = R_MOON_KM) -> str:
    """The mode of ``options``, or for ``"auto"`` the one :func:`choose_mode` gives the prior.

    Parameters
    ----------
    options : IdentifyOptions
    K : (3, 3); width : int
    prior_C : (3,)
        Prior camera centre, ME km.
    position_sigma_km, attitude_sigma_deg : float
        The prior's standard deviations.
    radius_km : float, optional
        The Moon's radius (``body.radius_km``), for the prior's altitude.

    Returns
    -------
    str
        ``"tracking"`` or ``"lost"``.
    """
    if options.mode != "auto":
        return options.mode
    alt = float(np.linalg.norm(np.asarray(prior_C, float)) - radius_km)
    return choose_mode(position_sigma_km, attitude_sigma_deg, altitude_km=alt, f_px=K[0, 0],
                       width=width, max_shift_fraction=options.max_shift_fraction)


def identify_frame(det_uv, det_d_px, catalogue, K, *, width: int, height: int, prior_R,
                   prior_C, position_sigma_km: float, attitude_sigma_deg: float, mode: str,
                   options: IdentifyOptions, index=None,
                   radius_km: float = R_MOON_KM) -> FrameIdentification:
    """Identify one image's detections in the catalogue, in the given mode.

    Tracking searches the catalogue craters within the reach of the footprint at the prior's
    attitude (whose far side reaches beyond a nadir view's when the camera is tilted),
    larger than ``min_diameter_km``; lost-in-space the whole catalogue, through ``index``.
    With fewer detections than ``min_inliers`` nothing is tried.

    Parameters
    ----------
    det_uv : (D, 2); det_d_px : (D,)
        Detections, ideal pinhole pixels.
    catalogue : pipeline.catalogue.catalogue.Catalogue
    K : (3, 3); width, height : int
    prior_R, prior_C : (3, 3), (3,)
        Prior ``cam_from_world`` rotation and camera centre (ME km).
    position_sigma_km, attitude_sigma_deg : float
    mode : str
        ``"tracking"`` or ``"lost"`` (:func:`frame_mode`).
    options : IdentifyOptions
    index : TriadIndex, optional
        The catalogue's triad index (lost mode only).
    radius_km : float, optional
        The Moon's radius (``body.radius_km``).

    Returns
    -------
    FrameIdentification
    """
    if mode not in ("tracking", "lost"):
        raise ValueError(f"mode must be 'tracking' or 'lost', got {mode!r}")
    if mode == "lost" and index is None:
        raise ValueError("lost mode needs the catalogue's triad index")
    det_uv = np.asarray(det_uv, float)
    C0, R0 = np.asarray(prior_C, float), np.asarray(prior_R, float)
    mo = options.match
    # (lost: a nadir view tilted as far as the query's tilt search allows)
    reach = footprint_reach_km(
        C0, K, width, height, extra_km=4 * position_sigma_km,
        cam_from_world=R0 if mode == "tracking" else None,
        tilt_deg=options.lost.max_tilt_deg if mode == "lost" else 0.0, radius_km=radius_km)
    rows = catalogue_near(catalogue, C0, reach_km=reach, min_diameter_km=options.min_diameter_km,
                          radius_km=radius_km)
    d_all = np.asarray(catalogue.column("diameter_km"), float)
    out = FrameIdentification(mode, None, "", rows, catalogue.xyz_km[rows], d_all[rows],
                              n_catalogue_near=int(len(rows)))
    if len(det_uv) < mo.min_inliers:
        out.reason = f"only {len(det_uv)} craters detected (< {mo.min_inliers})"
        return out
    prior = dict(width=width, height=height, prior_C=C0, position_sigma_km=position_sigma_km,
                 match=mo, radius_km=radius_km)
    if mode == "tracking":
        res = identify_tracking(det_uv, det_d_px, out.xyz_km, out.diameter_km, K, prior_R=R0,
                                attitude_sigma_deg=attitude_sigma_deg,
                                options=options.tracking, **prior)
    else:
        res = identify_lost(det_uv, det_d_px, catalogue.xyz_km, d_all, K, index,
                            options=options.lost, **prior)
        out.rows = np.arange(len(catalogue))  # lost mode indexes the whole catalogue
        out.xyz_km, out.diameter_km = catalogue.xyz_km, d_all
    out.result, out.reason = res, res.reason
    if res:
        out.residual_px = match_residuals_px(det_uv, out.xyz_km, out.diameter_km, K, res,
                                             rim_centre=mo.rim_centre)
    return out


def match_residuals_px(det_uv, cat_xyz, cat_d_km, K, res: Identification, *,
                       rim_centre: bool) -> np.ndarray:
    """Distance of each match's detection from its catalogue crater at the pose, ideal px.

    Parameters
    ----------
    det_uv : (D, 2)
        Detections, ideal px.
    cat_xyz : (N, 3); cat_d_km : (N,)
        The catalogue rows ``res.pairs[:, 1]`` index, ME km and km.
    K : (3, 3)
    res : Identification
    rim_centre : bool
        Predict the projected rim ellipse's centre (as guided matching did).

    Returns
    -------
    ndarray (P,)
    """
    pairs, pose = res.pairs, res.pose
    X = np.asarray(cat_xyz, float)[pairs[:, 1]]
    pred = project_points(K, pose.R, pose.t, X)[0]
    if rim_centre:
        pred = pred + rim_centre_offset_px(X, np.asarray(cat_d_km, float)[pairs[:, 1]], K,
                                           pose.R, pose.t)
    return np.linalg.norm(np.asarray(det_uv, float)[pairs[:, 0]] - pred, axis=1)
