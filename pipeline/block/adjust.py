"""The joint adjustment of a block of overlapping frames.

Unknowns:

* each frame's pose, 6 dof: a small rotation ``phi`` (rad, ``R = Exp(phi) R0``, on the left:
  the camera frame, as stage ``resect`` states its attitude covariance) and the camera
  centre's offset from ``C0`` (ME km);
* one position offset per catalogue crater, whitened by its catalogue error (east and north
  ``sigma_xy``, up ``sigma_h``), shared by every frame that sees it;
* the catalogue's regional offset: one east/north/up vector at the block's centroid, added to
  every crater, with its own prior (the part of the catalogue error that neighbouring
  craters share, docs/real-frames.md: 0.2-0.3 km along the track under the sample frames).
  With it, the craters' errors are correlated as they are, and the covariance of the
  frames' positions keeps the part that no number of shared craters can average out;
* each tie point's ground position (ME km), seen in two or more frames, with the DEM's
  height as its prior along the local vertical.

Measurements (each whitened by its sigma): the craters' and tie points' image positions
(raw pixels, through each frame's camera model), the crater and regional offsets against
their priors, the tie points' heights against the DEM, and the orbit: over a minute the
spacecraft falls freely, so for three frames in time order the second difference of the
centres equals the central gravity's acceleration times the time steps (exact to O(h^4)
for equal steps), with ``orbit_sigma_km`` as the process noise (gravity anomalies, the
times' error). Frames more than ``orbit_max_gap_s`` apart are not chained.

The solver is :func:`scipy.optimize.least_squares` (trust region reflective) with the
Jacobian's sparsity given (each frame's rows differenced on its own parameters) and a robust
loss on the image residuals (Huber's, as pseudo-residuals: the priors stay quadratic); the
covariance of the poses is the inverse of the normal matrix ``J^T J`` (sparse LU), scaled by
the a-posteriori variance factor ``chi2 / dof`` when that is above 1, as in stage ``resect``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from pipeline.geometry.camera import Pose, project_world
from pipeline.science.regression_diagnostics import tangent_basis

__all__ = ["GM_MOON_KM3_S2", "BlockFrame", "CraterTable", "TieSet", "BlockOptions",
           "BlockFit", "adjust_block", "enu_axes", "orbit_triples", "gravity_km_s2",
           "predict_on_orbit"]

#: forward-difference steps: rotation (rad) and position (km) of a pose, whitened offsets,
#: points (km)
_H_POSE = np.array([1e-7, 1e-7, 1e-7, 1e-5, 1e-5, 1e-5])
_H_W = 1e-5
_H_KM = 1e-5

#: the Moon's gravitational parameter, km^3 s^-2 (GRAIL, Konopliv et al. 2013)
GM_MOON_KM3_S2 = 4902.80


@dataclass
class BlockFrame:
    """One frame: its camera, a starting pose and its crater observations.

    Attributes
    ----------
    camera : camera model
        :mod:`pipeline.geometry.camera` protocol (``project``); pixels are the camera's own.
    R0 : ndarray, shape (3, 3)
        Starting ``cam_from_world`` rotation.
    C0 : ndarray, shape (3,)
        Starting camera centre, ME km.
    uv : ndarray, shape (N, 2)
        The image points of the craters' (rim-plane) centres, px.
    crater : ndarray, shape (N,), int
        Row of each observation in the :class:`CraterTable`.
    sigma_px : ndarray, shape (N,)
        Detection noise of each coordinate, px.
    time_s : float, optional
        Exposure time, s on any common scale (the orbit constraint needs it).
    """

    camera: object
    R0: np.ndarray
    C0: np.ndarray
    uv: np.ndarray
    crater: np.ndarray
    sigma_px: np.ndarray
    time_s: float | None = None


@dataclass(frozen=True)
class CraterTable:
    """The block's catalogue craters.

    Attributes
    ----------
    X : ndarray, shape (M, 3)
        Catalogue points, ME km (as the single-frame fit uses them: on the rim plane).
    sigma_xy_km : ndarray, shape (M,)
        Independent catalogue error of each crater, each of east and north, km.
    sigma_h_km : ndarray, shape (M,)
        ... and of its height, km.
    """

    X: np.ndarray
    sigma_xy_km: np.ndarray
    sigma_h_km: np.ndarray


@dataclass(frozen=True)
class TieSet:
    """Tie points: ground points seen in two or more frames, found by image matching.

    Attributes
    ----------
    X0 : ndarray, shape (T, 3)
        Starting ground points (the DEM's intersection), ME km.
    frame : ndarray, shape (K,), int
        Frame of each observation.
    point : ndarray, shape (K,), int
        Tie point of each observation.
    uv : ndarray, shape (K, 2)
        Image point of each observation, the frame camera's pixels.
    sigma_px : ndarray, shape (K,)
        Matching noise of each coordinate, px.
    sigma_h_km : float
        Error of the DEM height each point starts on, km.
    """

    X0: np.ndarray
    frame: np.ndarray
    point: np.ndarray
    uv: np.ndarray
    sigma_px: np.ndarray
    sigma_h_km: float = 0.2

    def __len__(self) -> int:
        return len(self.X0)


@dataclass(frozen=True)
class BlockOptions:
    """Options of :func:`adjust_block` (the command's ``block`` settings)."""

    regional_sigma_xy_km: float = 0.25   # the catalogue's regional error, east and north, km
    #                                      (0.2-0.3 km along track: docs/real-frames.md);
    #                                      0: no regional parameter
    regional_sigma_h_km: float = 0.05    # ... and up, km (crater heights come from the DEM)
    orbit: bool = True                   # the free-fall constraint between frames in time
    orbit_sigma_km: float = 0.01         # its process noise per second difference, km
    orbit_max_gap_s: float = 120.0       # frames further apart in time are not chained
    gm_km3_s2: float = GM_MOON_KM3_S2
    loss: str = "huber"                  # "huber" or "linear", on the image residuals only
    f_scale: float = 3.0                 # Huber's inlier scale, sigmas (the priors and the
    #                                      orbit stay quadratic: they are not outliers)
    max_nfev: int = 100
    covariance: str = "sparse"           # "sparse" (LU of J^T J) or "dense" (pinv; tests)
    jacobian: str = "frames"             # "frames" (each frame differenced on its own
    #                                      parameters) or "numeric" (scipy's, by sparsity)


@dataclass
class BlockFit:
    """Result of :func:`adjust_block`.

    Attributes
    ----------
    R : ndarray, shape (F, 3, 3)
        ``cam_from_world`` rotations.
    C : ndarray, shape (F, 3)
        Camera centres, ME km.
    cov : ndarray, shape (6F, 6F)
        Covariance of ``(phi_0, C_0, phi_1, C_1, ...)``, rad and km.
    regional_km : ndarray, shape (3,)
        The regional catalogue offset, ME km (zero without its parameter).
    regional_cov_km2 : ndarray, shape (3, 3)
    offsets_km : ndarray, shape (M, 3)
        Each crater's own offset, ME km.
    tie_X : ndarray, shape (T, 3)
        Adjusted tie points, ME km.
    chi2 : float
        Sum of the squared whitened residuals.
    dof : int
    variance_factor : float
        ``chi2 / dof``.
    crater_normalised : list of ndarray, shape (N_i, 2)
        Each frame's crater residuals (detected minus projected) in their sigmas.
    crater_residual_px : list of ndarray, shape (N_i, 2)
    tie_residual_px : ndarray, shape (K, 2)
        Each tie observation, measured minus projected, px.
    orbit_residual_km : ndarray, shape (P, 3)
        Each second difference minus gravity's, km.
    rms_px : ndarray, shape (F,)
        Crater reprojection RMS per frame, px (after the crater offsets).
    n_shared : int
        Craters seen by more than one frame.
    success : bool
    nfev : int
    """

    R: np.ndarray
    C: np.ndarray
    cov: np.ndarray
    regional_km: np.ndarray
    regional_cov_km2: np.ndarray
    offsets_km: np.ndarray
    tie_X: np.ndarray
    chi2: float
    dof: int
    variance_factor: float
    crater_normalised: list = field(default_factory=list)
    crater_residual_px: list = field(default_factory=list)
    tie_residual_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    orbit_residual_km: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rms_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_shared: int = 0
    success: bool = False
    nfev: int = 0

    def position_cov(self, i: int) -> np.ndarray:
        """Position covariance of frame ``i``, km^2, shape (3, 3)."""
        return self.cov[6 * i + 3:6 * i + 6, 6 * i + 3:6 * i + 6]

    def attitude_cov(self, i: int) -> np.ndarray:
        """Attitude covariance of frame ``i`` (``phi`` in the camera frame), rad^2, (3, 3)."""
        return self.cov[6 * i:6 * i + 3, 6 * i:6 * i + 3]


def enu_axes(X) -> np.ndarray:
    """Local east, north, up unit vectors (rows) at points on the sphere.

    Parameters
    ----------
    X : array_like, shape (M, 3)
        Points, ME km (east and north:
        :func:`pipeline.science.regression_diagnostics.tangent_basis`).

    Returns
    -------
    ndarray, shape (M, 3, 3)
    """
    X = np.asarray(X, float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"X must have shape (M, 3), got {X.shape}")
    up = X / np.linalg.norm(X, axis=1, keepdims=True)
    return np.concatenate([tangent_basis(X), up[:, None, :]], axis=1)


def gravity_km_s2(C, *, gm_km3_s2: float = GM_MOON_KM3_S2) -> np.ndarray:
    """The central gravity's acceleration at points ``C`` (..., 3), ME km: km s^-2."""
    C = np.asarray(C, float)
    r = np.linalg.norm(C, axis=-1, keepdims=True)
    return -gm_km3_s2 * C / r ** 3


def orbit_triples(times_s, *, max_gap_s: float) -> np.ndarray:
    """Consecutive triples of frames in time order, none two more than ``max_gap_s`` apart.

    Parameters
    ----------
    times_s : array_like, shape (F,)
        Exposure times, s (NaN: the frame takes no part).

    Returns
    -------
    ndarray, shape (P, 3), int
        Frame indices ``(a, b, c)`` with ``t_a < t_b < t_c``.
    """
    t = np.asarray(times_s, float)
    order = [i for i in np.argsort(t, kind="stable") if np.isfinite(t[i])]
    out = []
    for a, b, c in zip(order, order[1:], order[2:], strict=False):
        if 0 < t[b] - t[a] <= max_gap_s and 0 < t[c] - t[b] <= max_gap_s:
            out.append((a, b, c))
    return np.array(out, int).reshape(-1, 3)


def _orbit_residual(Ca, Cb, Cc, ta, tb, tc, gm):
    """Second difference of three centres minus free fall's, km, (..., 3)."""
    h1, h2 = tb - ta, tc - tb
    w = (h1 + h2) / 2.0
    return (h1 * Cc + h2 * Ca - (h1 + h2) * Cb) / w - gravity_km_s2(Cb, gm_km3_s2=gm) * h1 * h2


def predict_on_orbit(Ca, Cb, ta: float, tb: float, t: float, *,
                     gm_km3_s2: float = GM_MOON_KM3_S2) -> tuple[np.ndarray, np.ndarray]:
    """Where free fall puts the centre at time ``t``, given it at ``ta`` and ``tb``.

    ``C(t) = La Ca + Lb Cb + g/2 (t - ta)(t - tb)`` (the Lagrange line through the two and
    the constant acceleration ``g`` of central gravity at their mean).

    Parameters
    ----------
    Ca, Cb : array_like, shape (3,)
        Centres, ME km.
    ta, tb, t : float
        Times, s.

    Returns
    -------
    C : ndarray, shape (3,)
    L : ndarray, shape (2,)
        ``(La, Lb)``, the weights of ``Ca`` and ``Cb`` (for the prediction's covariance).
    """
    Ca, Cb = np.asarray(Ca, float), np.asarray(Cb, float)
    if tb == ta:
        raise ValueError("two different times are needed")
    La, Lb = (tb - t) / (tb - ta), (t - ta) / (tb - ta)
    g = gravity_km_s2((Ca + Cb) / 2, gm_km3_s2=gm_km3_s2)
    return La * Ca + Lb * Cb + 0.5 * g * (t - ta) * (t - tb), np.array([La, Lb])


def _check(frames, craters: CraterTable, ties: TieSet | None, baselines):
    if not frames:
        raise ValueError("a block needs at least one frame")
    X = np.asarray(craters.X, float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"X must have shape (M, 3), got {X.shape}")
    M = len(X)
    s_xy = np.broadcast_to(np.asarray(craters.sigma_xy_km, float), (M,))
    s_h = np.broadcast_to(np.asarray(craters.sigma_h_km, float), (M,))
    if np.any(s_xy <= 0) or np.any(s_h <= 0):
        raise ValueError("catalogue sigmas must be positive")
    for k, f in enumerate(frames):
        n = len(np.asarray(f.uv))
        if np.shape(f.uv) != (n, 2) or np.shape(f.crater) != (n,) or np.shape(f.sigma_px) != (n,):
            raise ValueError(f"frame {k}: uv (N, 2), crater (N,) and sigma_px (N,) must agree")
        if n and (np.min(f.crater) < 0 or np.max(f.crater) >= M):
            raise ValueError(f"frame {k}: crater rows outside the table of {M}")
    if ties is not None and len(ties.frame):
        K = len(ties.frame)
        if (np.shape(ties.point) != (K,) or np.shape(ties.uv) != (K, 2)
                or np.shape(ties.sigma_px) != (K,) or np.shape(ties.X0) != (len(ties.X0), 3)):
            raise ValueError("ties: frame (K,), point (K,), uv (K, 2), sigma_px (K,) and "
                             "X0 (T, 3) must agree")
        if np.min(ties.frame) < 0 or np.max(ties.frame) >= len(frames):
            raise ValueError("ties: frame index outside the block")
        if np.min(ties.point) < 0 or np.max(ties.point) >= len(ties.X0):
            raise ValueError("ties: point index outside X0")
        if not ties.sigma_h_km > 0:
            raise ValueError("ties: sigma_h_km must be positive")
    if baselines is not None and np.shape(baselines) != (len(frames) - 1, 3):
        raise ValueError(f"baselines must have shape ({len(frames) - 1}, 3), "
                         f"got {np.shape(baselines)}")
    return X, s_xy, s_h


def _sparsity(frames, M, n_reg, ties, triples, n_base):
    """Which parameters each residual depends on, in the row order of the residuals."""
    from scipy.sparse import coo_matrix

    F = len(frames)
    T = len(ties.X0) if ties is not None else 0
    o_cr, o_reg = 6 * F, 6 * F + 3 * M
    o_tie = o_reg + n_reg
    rows, cols = [], []
    r = 0

    def put(row_ids, col_ids):
        rr, cc = np.meshgrid(row_ids, col_ids, indexing="ij")
        rows.append(rr.ravel())
        cols.append(cc.ravel())

    for i, f in enumerate(frames):
        n = len(f.crater)
        if not n:
            continue
        obs_rows = r + np.arange(2 * n)
        put(obs_rows, 6 * i + np.arange(6))
        c = np.repeat(np.asarray(f.crater, int), 2)
        for d in range(3):
            rows.append(obs_rows)
            cols.append(o_cr + 3 * c + d)
        if n_reg:
            put(obs_rows, o_reg + np.arange(3))
        r += 2 * n
    put_diag = np.arange(3 * M)
    rows.append(r + put_diag)
    cols.append(o_cr + put_diag)
    r += 3 * M
    if n_reg:
        rows.append(r + np.arange(3))
        cols.append(o_reg + np.arange(3))
        r += 3
    if T:
        K = len(ties.frame)
        obs_rows = r + np.arange(2 * K)
        fr = np.repeat(np.asarray(ties.frame, int), 2)
        pt = np.repeat(np.asarray(ties.point, int), 2)
        for d in range(6):
            rows.append(obs_rows)
            cols.append(6 * fr + d)
        for d in range(3):
            rows.append(obs_rows)
            cols.append(o_tie + 3 * pt + d)
        r += 2 * K
        for d in range(3):
            rows.append(r + np.arange(T))
            cols.append(o_tie + 3 * np.arange(T) + d)
        r += T
    for trip in triples:
        put(r + np.arange(3), np.concatenate([6 * j + 3 + np.arange(3) for j in trip]))
        r += 3
    for i in range(n_base):
        put(r + np.arange(3), np.r_[6 * i + 3 + np.arange(3), 6 * (i + 1) + 3 + np.arange(3)])
        r += 3
    n_par = o_tie + 3 * T
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    S = coo_matrix((np.ones(len(rows), int), (rows, cols)), shape=(r, n_par)).tocsr()
    S.data[:] = 1
    return S


def adjust_block(frames, craters: CraterTable, *, ties: TieSet | None = None,
                 options: BlockOptions | None = None, baselines=None,
                 baseline_sigma_km: float = 0.05) -> BlockFit:
    """Joint poses of a block of frames (see the module's description of the model).

    Parameters
    ----------
    frames : sequence of BlockFrame
        The orbit constraint needs their ``time_s``; a frame without one is not chained.
    craters : CraterTable
        The craters the frames' observations index.
    ties : TieSet, optional
        Tie points between the frames.
    options : BlockOptions, optional
    baselines : array_like, shape (F - 1, 3), optional
        ``C[i + 1] - C[i]`` of consecutive frames, ME km, as measurements (from a trajectory
        known better in shape than in place, e.g. SPICE).
    baseline_sigma_km : float, optional
        Error of each baseline component, km.

    Returns
    -------
    BlockFit
    """
    opt = options or BlockOptions()
    X, s_xy, s_h = _check(frames, craters, ties, baselines)
    if ties is not None and not len(ties.frame):
        ties = None
    F, M = len(frames), len(X)
    T = len(ties.X0) if ties is not None else 0
    E = enu_axes(X)
    scale = np.c_[s_xy, s_xy, s_h]
    frames = [BlockFrame(f.camera, np.asarray(f.R0, float), np.asarray(f.C0, float),
                         np.asarray(f.uv, float).reshape(-1, 2), np.asarray(f.crater, int),
                         np.asarray(f.sigma_px, float), f.time_s) for f in frames]
    seen = np.zeros(M, int)
    for f in frames:
        seen[np.unique(f.crater)] += 1
    n_reg = 3 if opt.regional_sigma_xy_km > 0 and M else 0
    if n_reg:
        centre = np.mean(X, axis=0, keepdims=True)
        E_reg = enu_axes(centre)[0]
        s_reg = np.array([opt.regional_sigma_xy_km, opt.regional_sigma_xy_km,
                          max(opt.regional_sigma_h_km, 1e-9)])
    times = np.array([np.nan if f.time_s is None else float(f.time_s) for f in frames])
    triples = (orbit_triples(times, max_gap_s=opt.orbit_max_gap_s) if opt.orbit
               else np.zeros((0, 3), int))
    n_base = F - 1 if baselines is not None else 0
    if ties is not None:
        t_frame = np.asarray(ties.frame, int)
        t_point = np.asarray(ties.point, int)
        t_uv = np.asarray(ties.uv, float)
        t_sig = np.asarray(ties.sigma_px, float)
        X0t = np.asarray(ties.X0, float)
        up_t = X0t / np.linalg.norm(X0t, axis=1, keepdims=True)
        by_frame = [np.flatnonzero(t_frame == i) for i in range(F)]
    o_cr, o_reg = 6 * F, 6 * F + 3 * M
    o_tie = o_reg + n_reg

    def unpack(p):
        poses = p[:o_cr].reshape(F, 6)
        w = p[o_cr:o_reg].reshape(M, 3)
        offsets = np.einsum("mk,mkj->mj", w * scale, E)
        reg = (p[o_reg:o_tie] * s_reg) @ E_reg if n_reg else np.zeros(3)
        tie_X = X0t + p[o_tie:].reshape(T, 3) if T else np.zeros((0, 3))
        return poses, w, offsets, reg, tie_X

    def pose_of(poses, i):
        f = frames[i]
        return Rotation.from_rotvec(poses[i, :3]).as_matrix() @ f.R0, f.C0 + poses[i, 3:]

    def parts(p):
        poses, w, offsets, reg, tie_X = unpack(p)
        cr_res, tie_res = [], np.zeros((len(t_frame) if T else 0, 2))
        for i, f in enumerate(frames):
            pose = Pose.from_center(*pose_of(poses, i))
            pts = X[f.crater] + offsets[f.crater] + reg
            if T:
                pts = np.concatenate([pts, tie_X[t_point[by_frame[i]]]])
            uv, _ = project_world(f.camera, pose, pts)
            n = len(f.crater)
            cr_res.append(f.uv - uv[:n])
            if T:
                tie_res[by_frame[i]] = t_uv[by_frame[i]] - uv[n:]
        Cs = np.array([f.C0 for f in frames]) + poses[:, 3:]
        orb = (_orbit_residual(Cs[triples[:, 0]], Cs[triples[:, 1]], Cs[triples[:, 2]],
                               times[triples[:, 0], None], times[triples[:, 1], None],
                               times[triples[:, 2], None], opt.gm_km3_s2)
               if len(triples) else np.zeros((0, 3)))
        return poses, w, tie_X, cr_res, tie_res, orb, Cs

    if opt.loss not in ("huber", "linear"):
        raise ValueError(f"loss must be 'huber' or 'linear', got {opt.loss!r}")
    k_rob = float(opt.f_scale) if opt.loss == "huber" else np.inf

    def residuals(p):
        poses, w, tie_X, cr_res, tie_res, orb, Cs = parts(p)
        out = [_huber(r / f.sigma_px[:, None], k_rob).ravel()
               for r, f in zip(cr_res, frames, strict=True)]
        out.append(w.ravel())
        if n_reg:
            out.append(p[o_reg:o_tie])
        if T:
            out.append(_huber(tie_res / t_sig[:, None], k_rob).ravel())
            out.append(np.einsum("tj,tj->t", tie_X - X0t, up_t) / ties.sigma_h_km)
        out.append(orb.ravel() / opt.orbit_sigma_km)
        if n_base:
            out.append(((Cs[1:] - Cs[:-1] - np.asarray(baselines, float))
                        / baseline_sigma_km).ravel())
        r = np.concatenate(out)
        return np.where(np.isfinite(r), r, 1e6)

    n_par = o_tie + 3 * T
    row_cr = np.cumsum([0] + [2 * len(f.crater) for f in frames])
    r_prior = int(row_cr[-1])
    r_reg = r_prior + 3 * M
    r_tie = r_reg + n_reg
    K = len(t_frame) if T else 0
    r_h = r_tie + 2 * K
    r_orb = r_h + T
    r_base = r_orb + 3 * len(triples)
    n_res = r_base + 3 * n_base
    none = np.zeros(0, int)

    def predict(i, pose6, offsets, reg, tie_X):
        f = frames[i]
        R = Rotation.from_rotvec(pose6[:3]).as_matrix() @ f.R0
        pts = X[f.crater] + offsets[f.crater] + reg
        if T:
            pts = np.concatenate([pts, tie_X[t_point[by_frame[i]]]])
        return project_world(f.camera, Pose.from_center(R, f.C0 + pose6[3:]), pts)[0]

    def jacobian(p):
        """The Jacobian of :func:`residuals`: each frame's projections differenced on its
        own parameters only (forward differences), the linear rows exactly."""
        poses, w, offsets, reg, tie_X = unpack(p)
        rr, cc, vv = [], [], []

        def add(rows, cols, vals):
            rr.append(np.asarray(rows, int).ravel())
            cc.append(np.broadcast_to(cols, np.shape(rows)).ravel())
            vv.append(np.asarray(vals, float).ravel())

        for i, f in enumerate(frames):
            idx = by_frame[i] if T else none
            n, k = len(f.crater), len(idx)
            if n + k == 0:
                continue
            base = predict(i, poses[i], offsets, reg, tie_X)
            sig = np.r_[f.sigma_px, t_sig[idx]] if T else f.sigma_px
            rows = np.concatenate([row_cr[i] + np.arange(2 * n).reshape(n, 2),
                                   r_tie + 2 * idx[:, None] + np.arange(2)])
            for d in range(6):
                q = poses[i].copy()
                q[d] += _H_POSE[d]
                dp = (predict(i, q, offsets, reg, tie_X) - base) / _H_POSE[d]
                add(rows, 6 * i + d, -dp / sig[:, None])
            for d in range(3):
                w2 = w.copy()
                w2[:, d] += _H_W
                off2 = np.einsum("mk,mkj->mj", w2 * scale, E)
                tX2 = tie_X.copy()
                if T:
                    tX2[:, d] += _H_KM
                dp = predict(i, poses[i], off2, reg, tX2) - base
                add(rows[:n], (o_cr + 3 * f.crater + d)[:, None],
                    -dp[:n] / _H_W / sig[:n, None])
                if k:
                    add(rows[n:], (o_tie + 3 * t_point[idx] + d)[:, None],
                        -dp[n:] / _H_KM / sig[n:, None])
            if n_reg and n:
                for d in range(3):
                    q = p[o_reg:o_tie].copy()
                    q[d] += _H_W
                    dp = predict(i, poses[i], offsets, (q * s_reg) @ E_reg, tie_X)[:n] - base[:n]
                    add(rows[:n], o_reg + d, -dp / _H_W / sig[:n, None])
        add(r_prior + np.arange(3 * M), o_cr + np.arange(3 * M), np.ones(3 * M))
        if n_reg:
            add(r_reg + np.arange(3), o_reg + np.arange(3), np.ones(3))
        if T:
            add(r_h + np.repeat(np.arange(T), 3), o_tie + np.arange(3 * T),
                (up_t / ties.sigma_h_km).ravel())
        if len(triples):
            Cs = np.array([f.C0 for f in frames]) + poses[:, 3:]
            ta, tb, tc = (times[triples[:, j], None] for j in range(3))

            def orb(Ca, Cb, Cc):
                return _orbit_residual(Ca, Cb, Cc, ta, tb, tc, opt.gm_km3_s2) / opt.orbit_sigma_km

            C3 = [Cs[triples[:, j]] for j in range(3)]
            o0 = orb(*C3)
            rows = r_orb + 3 * np.arange(len(triples))[:, None] + np.arange(3)
            for j in range(3):
                for d in range(3):
                    C2 = [c.copy() for c in C3]
                    C2[j][:, d] += _H_KM
                    add(rows, (6 * triples[:, j] + 3 + d)[:, None], (orb(*C2) - o0) / _H_KM)
        if n_base:
            for i in range(n_base):
                rows = r_base + 3 * i + np.arange(3)
                add(rows, 6 * (i + 1) + 3 + np.arange(3), np.full(3, 1 / baseline_sigma_km))
                add(rows, 6 * i + 3 + np.arange(3), np.full(3, -1 / baseline_sigma_km))
        from scipy.sparse import coo_matrix

        v = np.concatenate(vv)
        rows_all = np.concatenate(rr)
        if np.isfinite(k_rob):
            _, _, _, cr_res, tie_res, _, _ = parts(p)
            z = np.zeros(n_res)
            for i, f in enumerate(frames):
                z[row_cr[i]:row_cr[i + 1]] = (cr_res[i] / f.sigma_px[:, None]).ravel()
            if T:
                z[r_tie:r_h] = (tie_res / t_sig[:, None]).ravel()
            v = v * _huber_slope(z, k_rob)[rows_all]
        v[~np.isfinite(v)] = 0.0
        return coo_matrix((v, (rows_all, np.concatenate(cc))),
                          shape=(n_res, n_par)).tocsr()

    if opt.jacobian == "numeric":
        jac_kw = {"jac_sparsity": _sparsity(frames, M, n_reg, ties, triples, n_base)}
    else:
        jac_kw = {"jac": jacobian}
    # (lsmr's default tolerances leave the steps inexact enough to double the iterations)
    res = least_squares(residuals, np.zeros(n_par), method="trf", x_scale="jac", ftol=1e-7,
                        max_nfev=opt.max_nfev, tr_options={"atol": 1e-10, "btol": 1e-10},
                        **jac_kw)
    nfev = res.nfev
    chi2 = float(res.fun @ res.fun)
    dof = max(len(res.fun) - n_par, 1)
    s2 = chi2 / dof
    want = np.r_[np.arange(6 * F), o_reg + np.arange(n_reg)]
    cov_sel = _inverse_columns(res.jac, want, dense=opt.covariance == "dense")
    cov_sel *= max(1.0, s2)
    cov = cov_sel[:6 * F, :6 * F]
    if n_reg:
        Cw = cov_sel[6 * F:, 6 * F:]
        A = E_reg.T * s_reg
        reg_cov = A @ Cw @ A.T
    else:
        reg_cov = np.zeros((3, 3))
    poses, w, tie_X, cr_res, tie_res, orb, _ = parts(res.x)
    _, _, offsets, reg, _ = unpack(res.x)
    R, C = (np.stack(a) for a in zip(*(pose_of(poses, i) for i in range(F)), strict=True))
    rms = np.array([float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if len(r) else np.nan
                    for r in cr_res])
    return BlockFit(R=R, C=C, cov=cov, regional_km=reg, regional_cov_km2=reg_cov,
                    offsets_km=offsets, tie_X=tie_X, chi2=chi2, dof=int(dof),
                    variance_factor=float(s2),
                    crater_normalised=[r / f.sigma_px[:, None] for r, f in
                                       zip(cr_res, frames, strict=True)],
                    crater_residual_px=cr_res, tie_residual_px=tie_res,
                    orbit_residual_km=orb, rms_px=rms, n_shared=int(np.sum(seen > 1)),
                    success=bool(res.success), nfev=int(nfev))


def _huber(z, k: float) -> np.ndarray:
    """Huber's pseudo-residual: ``z`` within ``k``, ``sign(z) sqrt(2 k |z| - k^2)`` beyond
    (its square is twice Huber's loss, so least squares on it is the robust fit)."""
    if not np.isfinite(k):
        return z
    a = np.abs(z)
    return np.where(a <= k, z, np.sign(z) * np.sqrt(np.maximum(2 * k * a - k * k, 0.0)))


def _huber_slope(z, k: float) -> np.ndarray:
    """The derivative of :func:`_huber` at ``z``."""
    a = np.abs(z)
    return np.where(a <= k, 1.0, k / np.sqrt(np.maximum(2 * k * a - k * k, 1e-300)))


def _inverse_columns(J, cols, *, dense: bool) -> np.ndarray:
    """Rows and columns ``cols`` of ``(J^T J)^-1``: sparse LU, or a dense pseudo-inverse."""
    from scipy import sparse

    if dense or not sparse.issparse(J):
        Jd = J.toarray() if sparse.issparse(J) else np.asarray(J)
        return np.linalg.pinv(Jd.T @ Jd)[np.ix_(cols, cols)]
    from scipy.sparse.linalg import splu

    N = (J.T @ J).tocsc()
    E = np.zeros((N.shape[0], len(cols)))
    E[cols, np.arange(len(cols))] = 1.0
    try:
        Z = splu(N).solve(E)
    except RuntimeError:  # singular: a parameter no measurement reaches
        return _inverse_columns(J, cols, dense=True)
    out = Z[cols]
    return (out + out.T) / 2
