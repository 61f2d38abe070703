"""The robust resection of a frame: RANSAC, weighted refinement, data snooping, re-admission
and re-association of the matches, then the integrity checks and the Cramer-Rao bound.

The matches live in one :class:`Matches` (a row per detection-crater pair, every column aligned,
with the pose-dependent columns recomputed by :meth:`Matches.at_pose`); the options in one
frozen :class:`ResectOptions` (the stage's config builds it); :func:`resect` returns a
:class:`Resection` that is falsy when the robust resection failed.

The loop, at each pose (``docs/resect.md``):

1. refine the pose by weighted maximum likelihood under the noise model (twice when the
   rim-ellipse centre offsets are removed: they depend on the pose);
2. re-admission: identify's matches outside RANSAC's single threshold (the larger craters,
   whose catalogue error is a fraction of the diameter) whose residual passes the chi2 test
   (2 dof) of the noise model at ``readmit_alpha`` join the inliers;
3. re-association: identify matched at its own unweighted pose, so what it left out depends on
   its prior; at the refined pose the detections it did not match are paired with catalogue
   craters it did not match (by the caller's ``match_at_pose``, identify's guided matching)
   and the same test admits them;
4. data snooping: the worst inlier beyond the chi2 quantile of ``snoop_alpha`` is dropped
   (RANSAC's 4 px threshold admits 5-sigma points when the noise is 0.6 px), at most one inlier
   in ``snoop_max_per``; steps 2 and 3 run only before any snooping, a bounded number of rounds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace

import numpy as np

from pipeline.core.chisquare import chi2_isf
from pipeline.geometry.selenography import R_MOON_KM
from pipeline.resect.noise import (
    NoiseModel,
    catalogue_sigmas,
    detection_sigmas,
    rim_plane_points,
)
from pipeline.resect.resection import (
    Check,
    PoseEstimate,
    bias_check,
    crlb_pose,
    estimate_pose,
    integrity_checks,
    point_covariance_px,
    refine_pose_weighted,
    refine_pose_with_bias,
    reprojection_residuals,
    rim_centre_offset_px,
    whitened_system,
)

#: ``match_at_pose(det_uv (D, 2), det_d_px (D,), cat_xyz_km (M, 3), cat_d_km (M,), K, R, C, *,
#: width, height, max_error_px, size_log_gate, error_rel, rim_centre) -> (P, 2) int``: pairs
#: (detection row, catalogue row) at a known pose, each row at most once
#: (``pipeline.identify.identification.guided_matching``; identify comes after resect in the
#: order of the parts, so the stage hands it in).
MatchAtPose = Callable[..., np.ndarray]

__all__ = ["MatchAtPose", "ResectOptions", "Observations", "Matches", "Resection", "resect",
           "reassociation_candidates", "fix_checks", "pose_bound", "nadir_gsd_km",
           "largest_sigma_km", "position_precision"]


@dataclass(frozen=True)
class ResectOptions:
    """Options of a resection; their defaults are the defaults of the ``resect`` config.

    Attributes
    ----------
    method : str
        Robust estimator: ``"pycolmap"`` or ``"opencv-<usac_magsac|usac_default|ransac>"``
        (the OpenCV ones: the baseline).
    max_error_px : float
        RANSAC inlier threshold, px.
    min_inliers : int
        Fewest inliers of a resection (RANSAC, data snooping and the integrity check).
    seed : int
        RANSAC's seed.
    noise : NoiseModel
        The noise model of detections and catalogue craters.
    rim_centre_correction : bool
        Remove the offset of the projected rim-ellipse centre from the projected centre.
    weighted : bool
        Weighted ML refinement under the noise model (off: RANSAC's pose, no snooping,
        re-admission or re-association).
    snoop_alpha : float
        Data snooping: drop the worst inlier below this p-value (0: off).
    snoop_max_per : int
        ... at most one inlier in this many.
    readmit_alpha : float
        Matches outside RANSAC's threshold whose residual passes the chi2 test at this p-value
        join the inliers (0: off).
    readmit_rounds : int
        At most this many rounds of re-admission.
    reassociate : bool
        At the refined pose, detections left unmatched are paired with unmatched catalogue
        craters and admitted by the same test (needs ``readmit_alpha > 0``).
    reassociate_size_log : float
        ... when their diameters agree within this (natural log).
    reassociate_rounds : int
        At most this many rounds of re-association.
    bias_sigma_px : float
        Prior sigma of a common image-plane bias (a nuisance), px; 0: none.
    height_sigma_km : float
        Prior sigma of a common height of the matched centres (a nuisance), km; 0: none.
    bias_alpha : float
        The estimated common bias must be consistent with its prior at this p-value.
    min_hull_fraction : float
        Smallest convex hull of the inliers, a fraction of the image area.
    chi2_alpha : float
        p-value threshold of the residuals' chi2 test.
    prior_alpha : float
        p-value threshold of the agreement with the prior (position and attitude).
    max_position_sigma_prior : float
        Largest position sigma of a fix along any direction as a fraction of the prior's
        sigma: a fix must improve on the prior to be one (check ``sigma_vs_prior``).
    max_position_sigma_km : float
        A cap on the largest position sigma, km (check ``position_sigma``) ...
    max_position_sigma_gsd : float
        ... and at most this many nadir ground sample distances (altitude / focal length);
        ``inf`` (no cap) by default: the precision is declared in ``fix.json``, a user who
        needs a bound (terrain-relative navigation) sets one.
    max_condition : float
        Largest condition number of the column-scaled weighted Jacobian.
    track_axis : str
        The image axis the ground track runs along, ``"u"`` (samples) or ``"v"`` (lines): the
        along-track axis of the declared precision is that axis of the camera made
        horizontal (``docs/resect.md``).
    """

    method: str = "pycolmap"
    max_error_px: float = 4.0
    min_inliers: int = 8
    seed: int = 0
    noise: NoiseModel = field(default_factory=NoiseModel)
    rim_centre_correction: bool = True
    weighted: bool = True
    snoop_alpha: float = 1e-3
    snoop_max_per: int = 10
    readmit_alpha: float = 1e-3
    readmit_rounds: int = 3
    reassociate: bool = True
    reassociate_size_log: float = 0.7
    reassociate_rounds: int = 2
    bias_sigma_px: float = 0.0
    height_sigma_km: float = 0.0
    bias_alpha: float = 1e-4
    min_hull_fraction: float = 0.05
    chi2_alpha: float = 1e-4
    prior_alpha: float = 1e-4
    max_position_sigma_prior: float = 0.5
    max_position_sigma_km: float = 5.0
    max_position_sigma_gsd: float = float("inf")
    max_condition: float = 1e10
    track_axis: str = "u"

    @classmethod
    def from_config(cls, section) -> ResectOptions:
        """The options of a config section: each field (and each :class:`NoiseModel`
        field) that ``section`` has by name; the others keep their defaults."""
        noise = NoiseModel.from_config(section)
        own = {f.name: getattr(section, f.name) for f in fields(cls)
               if f.name != "noise" and hasattr(section, f.name)}
        return cls(noise=noise, **own)

    @property
    def nuisances(self) -> bool:
        """Whether the weighted refinement estimates the common bias and height."""
        return self.weighted and (self.bias_sigma_px > 0 or self.height_sigma_km > 0)


@dataclass(frozen=True)
class Observations:
    """What a resection draws its matches from: the frame's detections and the catalogue.

    Attributes
    ----------
    det_uv : ndarray (D, 2)
        Detected centres, ideal pinhole pixels of ``K``.
    det_uv_raw : ndarray (D, 2)
        The same in raw image pixels.
    det_diameter_px : ndarray (D,)
        Detected diameters, px.
    cat_xyz_km : ndarray (M, 3)
        Catalogue centres, ME, km.
    cat_diameter_km : ndarray (M,)
    cat_ids : ndarray (M,) object
    K : ndarray (3, 3)
        Ideal pinhole intrinsics.
    width, height : int
        Image size, px.
    """

    det_uv: np.ndarray
    det_uv_raw: np.ndarray
    det_diameter_px: np.ndarray
    cat_xyz_km: np.ndarray
    cat_diameter_km: np.ndarray
    cat_ids: np.ndarray
    K: np.ndarray
    width: int
    height: int

    def matches(self, det_rows, cat_rows, *, noise: NoiseModel) -> Matches:
        """The pairs (``det_rows[i]``, ``cat_rows[i]``) with their noise, before any pose
        (offsets zero, covariances unset: :meth:`Matches.at_pose` fills them)."""
        d = np.asarray(det_rows, int).reshape(-1)
        c = np.asarray(cat_rows, int).reshape(-1)
        D_km = np.asarray(self.cat_diameter_km, float)[c]
        s_xy, s_h = catalogue_sigmas(D_km, model=noise)
        n = len(d)
        return Matches(
            det=d, cat=c, ids=np.asarray(self.cat_ids, dtype=object)[c],
            uv_det=self.det_uv[d], xyz_km=rim_plane_points(self.cat_xyz_km[c], D_km, model=noise),
            diameter_km=D_km,
            sigma_px=detection_sigmas(self.det_diameter_px[d], uv_px=self.det_uv_raw[d],
                                      width=self.width, height=self.height, model=noise),
            sigma_xy_km=s_xy, sigma_h_km=s_h, offset_px=np.zeros((n, 2)),
            cov_px=np.full((n, 2, 2), np.nan), inliers=np.ones(n, bool))


@dataclass(frozen=True)
class Matches:
    """Detection-crater pairs of a resection, one row each, every column aligned.

    Attributes
    ----------
    det : ndarray (N,) int
        Row of the detection (in ``craters.csv``).
    cat : ndarray (N,) int
        Row of the catalogue crater; ``ids`` (N,) object: its id.
    uv_det : ndarray (N, 2)
        Detected centre, ideal px.
    xyz_km : ndarray (N, 3)
        The crater's rim-plane centre (:func:`pipeline.resect.noise.rim_plane_points`), ME km.
    diameter_km : ndarray (N,)
    sigma_px : ndarray (N,)
        Detection noise per coordinate, px.
    sigma_xy_km, sigma_h_km : ndarray (N,)
        Catalogue position error, horizontal per axis and height, km.
    offset_px : ndarray (N, 2)
        Rim-ellipse centre minus projected centre at the current pose, ideal px (zero without
        the correction).
    cov_px : ndarray (N, 2, 2)
        Image covariance of the pair at the current pose (detection + catalogue), px^2.
    inliers : ndarray (N,) bool
    """

    det: np.ndarray
    cat: np.ndarray
    ids: np.ndarray
    uv_det: np.ndarray
    xyz_km: np.ndarray
    diameter_km: np.ndarray
    sigma_px: np.ndarray
    sigma_xy_km: np.ndarray
    sigma_h_km: np.ndarray
    offset_px: np.ndarray
    cov_px: np.ndarray
    inliers: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.det)
        for f in fields(self):
            if len(getattr(self, f.name)) != n:
                raise ValueError(f"Matches.{f.name} has {len(getattr(self, f.name))} rows, "
                                 f"det has {n}")

    def __len__(self) -> int:
        return len(self.det)

    @property
    def uv(self) -> np.ndarray:
        """Detected centres less the rim-ellipse offsets, ideal px, (N, 2): the image points
        of the rim-plane centres, the points the pose is fitted to."""
        return self.uv_det - self.offset_px

    @property
    def up(self) -> np.ndarray:
        """Unit radial vector at each rim-plane centre, (N, 3)."""
        return self.xyz_km / np.linalg.norm(self.xyz_km, axis=1, keepdims=True)

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))

    def take(self, index) -> Matches:
        """The rows ``index`` (a bool mask or integer rows), every column alike."""
        return Matches(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def concat(self, other: Matches) -> Matches:
        """These rows followed by ``other``'s."""
        return Matches(**{f.name: np.concatenate([getattr(self, f.name), getattr(other, f.name)])
                          for f in fields(self)})

    def with_columns(self, **columns) -> Matches:
        """A copy with the named columns replaced (each of ``len(self)`` rows)."""
        return replace(self, **columns)

    def at_pose(self, K, R, t, *, rim_centre: bool) -> Matches:
        """The pose-dependent columns at ``(R, t)``: the rim-ellipse offsets (when
        ``rim_centre``) and the image covariances."""
        off = (rim_centre_offset_px(self.xyz_km, self.diameter_km, K, R, t) if rim_centre
               else self.offset_px)
        return self.with_columns(offset_px=off, cov_px=self.covariance_at(K, R, t))

    def covariance_at(self, K, R, t) -> np.ndarray:
        """Image covariance of each pair at ``(R, t)``, (N, 2, 2) px^2."""
        return point_covariance_px(self.xyz_km, K, R, t, sigma_px=self.sigma_px,
                                   sigma_xy_km=self.sigma_xy_km, sigma_h_km=self.sigma_h_km)

    def mahalanobis2(self, K, R, t, *, height_km: float = 0.0, bias_px=(0.0, 0.0)
                     ) -> np.ndarray:
        """Squared Mahalanobis distance of each pair's residual under its ``cov_px``, (N,):
        the centres raised by the common ``height_km``, less the common image ``bias_px``."""
        r = reprojection_residuals(self.uv, self.xyz_km + height_km * self.up, K, R, t) \
            - np.asarray(bias_px, float)
        return np.einsum("ni,nij,nj->n", r, np.linalg.inv(self.cov_px), r)


@dataclass(frozen=True)
class Resection:
    """A resection's outcome; falsy when the robust resection failed (``reason`` says why).

    Attributes
    ----------
    est : PoseEstimate
        The pose, its covariance (scaled by ``max(1, chi2 / dof)``), residual RMS; its
        ``inliers`` those of ``matches``.
    matches : Matches
        Every pair considered, at the final pose.
    m2 : ndarray (N,)
        Squared Mahalanobis distance of each pair at the final pose.
    bias_px : ndarray (2,)
        Estimated common image bias, px (zero without that nuisance).
    bias_cov_px2 : ndarray (2, 2) or None
        Its covariance, when estimated.
    height_km, height_sigma_km : float
        Estimated common height of the centres and its sigma, km (zero without it).
    n_snooped, n_readmitted, n_reassociated : int
    reason : str
    """

    est: PoseEstimate
    matches: Matches | None = None
    m2: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bias_px: np.ndarray = field(default_factory=lambda: np.zeros(2))
    bias_cov_px2: np.ndarray | None = None
    height_km: float = 0.0
    height_sigma_km: float = 0.0
    n_snooped: int = 0
    n_readmitted: int = 0
    n_reassociated: int = 0
    reason: str = ""

    def __bool__(self) -> bool:
        return bool(self.est)


@dataclass
class _Refined:
    """One weighted refinement: the pose, its covariance and the nuisances."""

    R: np.ndarray
    t: np.ndarray
    cov: np.ndarray
    bias_px: np.ndarray
    bias_cov_px2: np.ndarray | None
    height_km: float
    height_sigma_km: float


def _refine(m: Matches, est: PoseEstimate, K, opts: ResectOptions, prev: _Refined) -> _Refined:
    """Weighted ML refinement of ``est`` on the inliers of ``m``, the covariance scaled by
    ``max(1, chi2 / dof)``; with the nuisances when ``opts.nuisances``."""
    inl = m.inliers
    n_in = m.n_inliers
    uv, X, cov = m.uv[inl], m.xyz_km[inl], m.cov_px[inl]
    if not opts.nuisances:
        R1, t1, cov_w, chi2 = refine_pose_weighted(uv, X, K, est.R, est.t, cov)
        factor = max(1.0, chi2 / max(2 * n_in - 6, 1))
        return _Refined(R1, t1, cov_w * factor, prev.bias_px, prev.bias_cov_px2,
                        prev.height_km, prev.height_sigma_km)
    R1, t1, nuis, cov9, chi2 = refine_pose_with_bias(
        uv, X, K, est.R, est.t, cov, bias_sigma_px=opts.bias_sigma_px,
        height_sigma_km=opts.height_sigma_km)
    factor = max(1.0, chi2 / max(2 * n_in - 6, 1))
    cov_b = cov9[6:8, 6:8] * factor if opts.bias_sigma_px > 0 else prev.bias_cov_px2
    return _Refined(R1, t1, cov9[:6, :6] * factor, nuis[:2], cov_b, float(nuis[2]),
                    float(np.sqrt(cov9[8, 8] * factor)))


def _initial(obs: Observations, m: Matches, opts: ResectOptions) -> tuple[PoseEstimate, Matches]:
    """RANSAC on the pairs; with the rim-centre correction, RANSAC again on the centres less
    the offsets at the first pose (its pose kept when it succeeds, else the offsets zero)."""
    ransac = {"method": opts.method, "width": obs.width, "height": obs.height,
              "max_error_px": opts.max_error_px, "min_inliers": opts.min_inliers,
              "seed": opts.seed}
    K = obs.K
    est = estimate_pose(m.uv_det, m.xyz_km, K, **ransac)
    if not est:
        return est, m
    if opts.rim_centre_correction:
        off = rim_centre_offset_px(m.xyz_km, m.diameter_km, K, est.R, est.t)
        est2 = estimate_pose(m.uv_det - off, m.xyz_km, K, **ransac)
        if est2:
            est = est2
            m = m.with_columns(offset_px=rim_centre_offset_px(m.xyz_km, m.diameter_km, K,
                                                              est.R, est.t))
    m = m.with_columns(cov_px=m.covariance_at(K, est.R, est.t), inliers=est.inliers)
    return est, m


def reassociation_candidates(obs: Observations, m: Matches, R, t, *, options: ResectOptions,
                             match_at_pose: MatchAtPose) -> Matches:
    """Pairs of a detection and a catalogue crater, neither matched yet, at a pose.

    ``match_at_pose`` (identify's guided matching: one-to-one, nearest first) pairs every
    detection with the rim-plane centres of the catalogue at ``(R, t)`` within the gate
    ``hypot(max_error_px, 4 cat_sigma_xy_rel D)`` and the size gate
    ``reassociate_size_log``; the pairs whose detection or crater is in ``m`` are left out.

    Returns
    -------
    Matches
        The new pairs at ``(R, t)`` (offsets, covariances), all marked inliers; the caller
        admits them by the noise model's chi2 test.
    """
    noise = options.noise
    C = -np.asarray(R).T @ np.asarray(t)
    pairs = np.asarray(match_at_pose(
        obs.det_uv, obs.det_diameter_px,
        rim_plane_points(obs.cat_xyz_km, obs.cat_diameter_km, model=noise),
        obs.cat_diameter_km, obs.K, R, C, width=obs.width, height=obs.height,
        max_error_px=options.max_error_px, size_log_gate=options.reassociate_size_log,
        error_rel=4.0 * noise.cat_sigma_xy_rel, rim_centre=options.rim_centre_correction),
        int).reshape(-1, 2)
    if len(pairs) == 0:
        return obs.matches([], [], noise=noise)
    new = ~np.isin(pairs[:, 0], m.det) & ~np.isin(pairs[:, 1], m.cat)
    cand = obs.matches(pairs[new, 0], pairs[new, 1], noise=noise)
    return cand.at_pose(obs.K, R, t, rim_centre=options.rim_centre_correction)


def resect(obs: Observations, det_rows, cat_rows, *, options: ResectOptions,
           match_at_pose: MatchAtPose | None = None) -> Resection:
    """The robust resection of a frame from its matches (the loop of the module docstring).

    Parameters
    ----------
    obs : Observations
        The frame's detections and the catalogue.
    det_rows, cat_rows : array_like (N,) int
        The matches: detection rows and catalogue rows, pairwise.
    options : ResectOptions
    match_at_pose : callable, optional
        The one-to-one matcher of detections and catalogue craters at a known pose
        (:data:`MatchAtPose`: ``pipeline.identify.identification.guided_matching``) that
        re-association pairs with; without it there is no re-association.

    Returns
    -------
    Resection
        Falsy with the estimator's reason when RANSAC found no pose.
    """
    opts = options
    K = obs.K
    m = obs.matches(det_rows, cat_rows, noise=opts.noise)
    est, m = _initial(obs, m, opts)
    if not est:
        return Resection(est=est, reason=est.reason)
    use_cc = opts.rim_centre_correction
    ref = _Refined(est.R, est.t, est.cov, np.zeros(2), None, 0.0, 0.0)
    snoop = opts.snoop_alpha if opts.weighted else 0.0
    readmit = opts.readmit_alpha if opts.weighted else 0.0
    max_snoop = max(1, m.n_inliers // opts.snoop_max_per)
    n_snooped = n_readmitted = n_reassociated = readmit_rounds = reassoc_rounds = 0
    while True:
        if opts.weighted:
            for _ in range(2 if use_cc else 1):
                ref = _refine(m, est, K, opts, ref)
                if use_cc:
                    m = m.with_columns(offset_px=rim_centre_offset_px(
                        m.xyz_km, m.diameter_km, K, ref.R, ref.t))
                inl = m.inliers
                rms = float(np.sqrt(np.mean(np.sum(reprojection_residuals(
                    m.uv[inl], m.xyz_km[inl], K, ref.R, ref.t) ** 2, axis=1))))
                est = replace(est, R=ref.R, t=ref.t, cov=ref.cov, rms_px=rms)
                m = m.with_columns(cov_px=m.covariance_at(K, est.R, est.t))
        m2 = m.mahalanobis2(K, est.R, est.t, height_km=ref.height_km, bias_px=ref.bias_px)
        gate = chi2_isf(readmit, 2) if readmit > 0 else 0.0
        if readmit > 0 and n_snooped == 0 and readmit_rounds < opts.readmit_rounds:
            new = ~m.inliers & (m2 <= gate)
            if new.any():
                m = m.with_columns(inliers=m.inliers | new)
                n_readmitted += int(new.sum())
                readmit_rounds += 1
                continue
        if (opts.reassociate and match_at_pose is not None and readmit > 0 and n_snooped == 0
                and reassoc_rounds < opts.reassociate_rounds):
            reassoc_rounds += 1
            cand = reassociation_candidates(obs, m, est.R, est.t, options=opts,
                                            match_at_pose=match_at_pose)
            if len(cand):
                ok = cand.mahalanobis2(K, est.R, est.t, height_km=ref.height_km,
                                       bias_px=ref.bias_px) <= gate
                if ok.any():
                    m = m.concat(cand.take(ok))
                    n_reassociated += int(ok.sum())
                    continue
        n_in = m.n_inliers
        if snoop <= 0 or n_in - 1 < opts.min_inliers or n_snooped >= max_snoop:
            break
        worst = int(np.argmax(m2[m.inliers]))
        if m2[m.inliers][worst] <= chi2_isf(snoop, 2):
            break
        inl = m.inliers.copy()
        inl[np.flatnonzero(inl)[worst]] = False
        m = m.with_columns(inliers=inl)
        n_snooped += 1
    return Resection(est=replace(est, inliers=m.inliers), matches=m, m2=m2,
                     bias_px=ref.bias_px, bias_cov_px2=ref.bias_cov_px2,
                     height_km=ref.height_km, height_sigma_km=ref.height_sigma_km,
                     n_snooped=n_snooped, n_readmitted=n_readmitted,
                     n_reassociated=n_reassociated)


def nadir_gsd_km(center_km, K, *, radius_km: float = R_MOON_KM) -> float:
    """Ground sample distance at nadir of a camera at ``center_km`` (3,) ME km: altitude over
    the sphere of ``radius_km`` (at least 1 m) divided by the focal length ``K[0, 0]``, km."""
    return max(float(np.linalg.norm(center_km)) - radius_km, 1e-3) / float(K[0, 0])


def fix_checks(res: Resection, obs: Observations, *, prior_center_km, prior_position_sigma_km,
               prior_R, prior_attitude_sigma_deg, options: ResectOptions,
               radius_km: float = R_MOON_KM) -> list[Check]:
    """The integrity checks of a resection: :func:`pipeline.resect.resection.integrity_checks`
    (residuals against the noise model, agreement with the prior, a geometry that is not
    degenerate, the optional sigma cap ``position_sigma``), ``sigma_vs_prior`` (the largest
    position sigma at most ``max_position_sigma_prior`` times the prior's) and, with the bias
    nuisance, :func:`~pipeline.resect.resection.bias_check`.

    Parameters
    ----------
    res : Resection
        A successful resection.
    obs : Observations
    prior_center_km : array_like (3,)
        The prior camera centre, ME km; ``prior_position_sigma_km`` its isotropic sigma, km.
    prior_R : array_like (3, 3)
        The prior ``cam_from_world`` rotation; ``prior_attitude_sigma_deg`` its sigma per
        axis, deg.
    options : ResectOptions
    radius_km : float
        The Moon's radius, km (the nadir GSD of the position sigma's limit).

    Returns
    -------
    list of Check
    """
    opts, est, m = options, res.est, res.matches
    gsd_km = nadir_gsd_km(est.center_km, obs.K, radius_km=radius_km)
    sigma_cap = min(opts.max_position_sigma_km, opts.max_position_sigma_gsd * gsd_km)
    X_h = m.xyz_km + res.height_km * m.up
    checks = integrity_checks(
        est, m.uv, X_h, obs.K, width=obs.width, height=obs.height, sigma_px=m.sigma_px,
        prior_center_km=np.asarray(prior_center_km, float),
        prior_position_sigma_km=prior_position_sigma_km,
        prior_R=np.asarray(prior_R, float), prior_attitude_sigma_deg=prior_attitude_sigma_deg,
        min_inliers=opts.min_inliers, min_hull_fraction=opts.min_hull_fraction,
        chi2_alpha=opts.chi2_alpha, prior_alpha=opts.prior_alpha,
        max_position_sigma_km=sigma_cap, max_condition=opts.max_condition,
        cov_px=m.cov_px if opts.weighted else None,
        bias_px=res.bias_px if res.bias_cov_px2 is not None else None)
    smax = largest_sigma_km(est.cov[3:, 3:])
    limit = opts.max_position_sigma_prior * float(prior_position_sigma_km)
    checks.append(Check("sigma_vs_prior", smax, limit, smax <= limit,
                        f"largest position sigma, km, against {opts.max_position_sigma_prior:g} "
                        f"x the prior's {float(prior_position_sigma_km):g} km"))
    if res.bias_cov_px2 is not None:
        checks.append(bias_check(res.bias_px, res.bias_cov_px2,
                                 bias_sigma_px=opts.bias_sigma_px, alpha=opts.bias_alpha))
    return checks


def largest_sigma_km(cov_km2) -> float:
    """Largest standard deviation of a position covariance (3, 3) along any direction, km
    (``inf`` when it is not finite)."""
    cov = np.asarray(cov_km2, float)
    if not np.all(np.isfinite(cov)):
        return float("inf")
    return float(np.sqrt(max(float(np.linalg.eigvalsh(cov).max()), 0.0)))


def position_precision(cov_km2, center_km, R, *, gsd_km: float, track_axis: str = "u") -> dict:
    """The declared precision of a position: its sigma along the track, across it and
    radially, in km and in nadir ground sample distances.

    Parameters
    ----------
    cov_km2 : array_like (3, 3)
        Position covariance, ME, km^2.
    center_km : array_like (3,)
        The position, ME km (its radial direction is "up").
    R : array_like (3, 3)
        ``cam_from_world`` rotation: the along-track axis is the camera's ``track_axis``
        (``"u"``: +x, ``"v"``: +y) made horizontal, the cross-track axis ``up x along``.
    gsd_km : float
        Nadir ground sample distance, km.
    track_axis : {"u", "v"}

    Returns
    -------
    dict
        ``sigma_max_km``, ``sigma_max_gsd`` (along the worst direction), ``sigma_km`` and
        ``sigma_gsd`` (each ``{"along_track", "cross_track", "radial"}``), ``gsd_nadir_km``,
        ``axes`` (how the axes are defined).
    """
    if track_axis not in ("u", "v"):
        raise ValueError(f"track_axis must be 'u' or 'v', got {track_axis!r}")
    cov = np.asarray(cov_km2, float).reshape(3, 3)
    up = np.asarray(center_km, float) / np.linalg.norm(center_km)
    axis = np.asarray(R, float)[0 if track_axis == "u" else 1]  # camera axis in the world
    along = axis - (axis @ up) * up
    along /= np.linalg.norm(along)
    cross = np.cross(up, along)
    sig = {name: float(np.sqrt(max(a @ cov @ a, 0.0)))
           for name, a in (("along_track", along), ("cross_track", cross), ("radial", up))}
    smax = largest_sigma_km(cov)
    return {"sigma_max_km": smax, "sigma_max_gsd": smax / gsd_km, "sigma_km": sig,
            "sigma_gsd": {k: v / gsd_km for k, v in sig.items()}, "gsd_nadir_km": gsd_km,
            "axes": f"along_track: the camera's {track_axis} axis made horizontal at the "
                    "position; cross_track: up x along_track; radial: up (ME)"}


def pose_bound(res: Resection, K, *, options: ResectOptions) -> np.ndarray:
    """The Cramer-Rao bound of ``(phi [rad], C [km])`` at the resection's pose, (6, 6): of the
    weighted model (the nuisances marginalised when estimated), else of the detection noise
    alone."""
    m, est, opts = res.matches, res.est, options
    inl = m.inliers
    if not opts.weighted:
        return crlb_pose(m.xyz_km[inl], K, est.R, est.t, sigma_px=m.sigma_px[inl])
    if opts.nuisances:
        return refine_pose_with_bias(
            m.uv[inl], m.xyz_km[inl], K, est.R, est.t, m.cov_px[inl], n_iter=0,
            bias_sigma_px=opts.bias_sigma_px, height_sigma_km=opts.height_sigma_km)[3][:6, :6]
    J = whitened_system(m.uv[inl], m.xyz_km[inl], K, est.R, est.t, m.cov_px[inl])[1]
    return np.linalg.inv(J.T @ J)
