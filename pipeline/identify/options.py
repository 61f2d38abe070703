"""Options of crater identification, each default written once.

:class:`MatchOptions` (the gates' noise scale, the RANSAC over poses and guided matching) is
shared by both modes; :class:`TrackingOptions` and :class:`LostOptions` hold what only one
mode uses; :class:`IdentifyOptions` gathers them with the choice of the mode and of the
catalogue neighbourhood for :func:`pipeline.identify.frame.identify_frame`. The stage's
configuration (``stages/identify.py``) builds them and takes its defaults from these classes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["MatchOptions", "TrackingOptions", "LostOptions", "IdentifyOptions"]


@dataclass(frozen=True)
class MatchOptions:
    """The gates' noise scale, the RANSAC over poses and guided matching (both modes).

    Attributes
    ----------
    gate_sigma_px : float
        Scale of identify's gates per coordinate, px: the detection term of the tracking
        position gates, and the unit of the RANSAC / guided-matching threshold
        (:attr:`inlier_px`). Wider than the measured detection noise (``resect.sigma_px``) so
        that the gates keep the true matches of a noisier detector.
    max_error_px : float or None
        RANSAC / guided matching threshold, px; None: 4 ``gate_sigma_px``.
    match_sigma_rel : float
        Growth of a match's centre noise with its diameter (catalogue + detection): the
        guided-matching gate grows with it (0: one threshold).
    min_inliers : int
        Fewest matches of an identification.
    method : str
        Resection method (:func:`pipeline.resect.resection.estimate_pose`).
    seed : int
        Seed of the RANSACs and the sampled pre-alignments.
    rim_centre : bool
        Guided matching predicts rim-ellipse centres
        (:func:`pipeline.resect.resection.rim_centre_offset_px`), for detections that are
        ellipse centres (the detect stage), not projected points.
    """

    gate_sigma_px: float = 1.0
    max_error_px: float | None = None
    match_sigma_rel: float = 0.03
    min_inliers: int = 8
    method: str = "pycolmap"
    seed: int = 0
    rim_centre: bool = True

    @property
    def inlier_px(self) -> float:
        """The RANSAC / guided matching threshold, px: ``max_error_px``, or by default 4
        ``gate_sigma_px`` (measured: a fixed 4 px truncates 2 px noise, whose covariances
        come out too small, docs/identify.md)."""
        if self.max_error_px is not None:
            return float(self.max_error_px)
        return 4.0 * self.gate_sigma_px

    @property
    def gate_rel(self) -> float:
        """Growth of the guided matching's gate with the predicted diameter ``D`` (px): the
        gate is ``hypot(inlier_px, gate_rel * D)``, the same number of sigmas for every match
        under the noise :func:`pipeline.resect.noise.sigma_model` with ``gate_sigma_px`` and
        ``match_sigma_rel``, ``hypot(gate_sigma_px, match_sigma_rel * D)``."""
        return self.inlier_px / self.gate_sigma_px * self.match_sigma_rel


@dataclass(frozen=True)
class TrackingOptions:
    """Options of tracking mode (:func:`pipeline.identify.identification.identify_tracking`).

    Attributes
    ----------
    gate_alpha : float
        Chi2 p-value (2 dof) of the position gates (:func:`gate_candidates`).
    size_sigma : float
        Standard deviation of ``log(detected / predicted diameter)``; combined with the
        relative range uncertainty ``position_sigma / range``.
    size_gate_sigma : float
        Size gate in those sigmas.
    prealign_tol_px : float
        Tolerance of the 2D similarity pre-alignment (:func:`prealign_similarity`) that thins
        the candidates before the pose RANSAC, px.
    sure_fraction : float
        The pose RANSAC runs on up to four pre-alignments (the Hough vote's first) and keeps
        the pose with the most inliers; once a pose's inliers are at least this fraction of
        the distinct detections among its candidates, the remaining pre-alignments are not
        tried (a pose from a chance pattern explains a few per cent; the right ones 0.92-1.2
        of the correspondence views' and 0.48-1.25 of the rendered frames', above 1 where a
        detection pairs with two catalogue rows of one crater: docs/identify.md).
    """

    gate_alpha: float = 1e-4
    size_sigma: float = 0.2
    size_gate_sigma: float = 3.5
    prealign_tol_px: float = 20.0
    sure_fraction: float = 0.5


@dataclass(frozen=True)
class LostOptions:
    """Options of lost-in-space mode (:func:`pipeline.identify.identification.identify_lost`).

    Attributes
    ----------
    n_det_max : int
        Triads are formed among this many largest detections (those whose rays meet the
        sphere of the nadir model).
    neighbours : int
        Each of them pairs with its this many nearest neighbours on the ground (0: all
        triads; :func:`image_triads`).
    ratio_tol : float
        Largest difference of each side ratio between image and catalogue triads.
    size_log_tol : float
        Largest difference of ``log(diameter / longest side)`` per vertex.
    max_hypotheses : int
        Hypotheses verified, best voted first (over all vote clusters).
    verify_px : float
        A detection supports a hypothesis when a projected catalogue crater is this close, px.
    accept_fraction : float
        Verification stops at a hypothesis supported by this fraction of the detections.
    size_log_gate : float
        Size gate of the verification and the guided matching, ``|log(D_det / D_pred)|``.
    nadir_tol_km : float
        Radius of the vote on the sub-camera point implied by each triad hit, km (a nadir
        view is assumed for the vote only; tilt moves it by about ``altitude * tilt``).
    max_clusters : int
        Vote clusters tried, densest first, while no hypothesis reaches ``accept_fraction``
        (3 instead of 1 fixed no more views in the lost suite: measured, docs/identify.md).
    n_det_first : int
        When >= 3, a first pass with the ``n_det_first`` largest detections, the full
        ``n_det_max`` one only when it fails (0: one pass).
    max_tilt_deg, tilt_step_deg : float
        When the nadir model fails, the query is repeated for the tilted cameras of
        :func:`tilt_hypotheses` (``max_tilt_deg`` 0: nadir only); the first identified wins.
        A tilted view distorts the triads of the nadir model by about 0.004 per degree of
        tilt in the side ratios (measured), above ``ratio_tol``.
    """

    n_det_max: int = 100
    neighbours: int = 10
    ratio_tol: float = 0.015
    size_log_tol: float = 0.35
    max_hypotheses: int = 4000
    verify_px: float = 6.0
    accept_fraction: float = 0.5
    size_log_gate: float = 0.7
    nadir_tol_km: float = 15.0
    max_clusters: int = 1
    n_det_first: int = 0
    max_tilt_deg: float = 18.0
    tilt_step_deg: float = 6.0


@dataclass(frozen=True)
class IdentifyOptions:
    """Options of :func:`pipeline.identify.frame.identify_frame`: the mode, the catalogue
    neighbourhood, and the options of matching and of each mode.

    Attributes
    ----------
    mode : str
        ``"auto"`` (:func:`choose_mode` from the prior), ``"tracking"`` or ``"lost"``.
    max_shift_fraction : float
        ``auto``: tracking while the prior's 3-sigma image shift is below this fraction of
        the image width.
    min_diameter_km : float
        Catalogue craters smaller than this are ignored (tracking), km.
    match : MatchOptions
    tracking : TrackingOptions
    lost : LostOptions
    """

    mode: str = "auto"
    max_shift_fraction: float = 0.25
    min_diameter_km: float = 0.0
    match: MatchOptions = field(default_factory=MatchOptions)
    tracking: TrackingOptions = field(default_factory=TrackingOptions)
    lost: LostOptions = field(default_factory=LostOptions)
