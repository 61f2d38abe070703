"""Joint fix of a strip of frames: the craters they share and the orbit's baselines.

A single-frame fix (stage ``resect``) treats the catalogue error of each crater as noise of
that frame. Frames of one strip see the same craters, so the same catalogue errors, and those
errors then move the frames' fixes together or apart in ways their covariances do not show.
:func:`fit_strip` estimates all poses at once with one position offset per crater (a
parameter with the catalogue error as its prior, shared by every frame that sees the crater)
and, optionally, the baselines between consecutive frames (``C[i+1] - C[i]``) as
measurements: over seconds an orbit's shape is known far better than where it is (for the
Apollo 15 frames, SPICE baselines agree with an independent registration to 0.2-0.3 km while
its positions are 1.3 km off; docs/real-frames.md).

This is the analysis form of the block adjustment (:func:`pipeline.block.adjust.adjust_block`,
which owns the model and the solver), with the catalogue error independent per crater, no
regional offset, no tie points, no free-fall constraint and a plain least-squares loss: the
model the strip analyses of docs/real-frames.md were made with. ``selenofix block``
(docs/block.md) is the declared joint fix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.block.adjust import BlockFrame, BlockOptions, CraterTable, adjust_block, enu_axes

__all__ = ["StripFrame", "StripFit", "fit_strip", "enu_axes"]


@dataclass
class StripFrame:
    """One frame of a strip: its camera, a starting pose and its crater observations.

    Attributes
    ----------
    camera : camera model
        :mod:`pipeline.geometry.camera` protocol (``project``); pixels are the camera's own (raw).
    R0 : ndarray, shape (3, 3)
        Starting ``cam_from_world`` rotation.
    C0 : ndarray, shape (3,)
        Starting camera centre, ME km.
    uv : ndarray, shape (N, 2)
        Detected crater centres, px.
    crater : ndarray, shape (N,), int
        Row of each observation in the strip's crater table (``X`` of :func:`fit_strip`).
    sigma_px : ndarray, shape (N,)
        Detection noise of each coordinate, px.
    offset_px : ndarray, shape (N, 2), optional
        Added to each projection (e.g. the rim-ellipse centre offset of stage ``resect``).
    """

    camera: object
    R0: np.ndarray
    C0: np.ndarray
    uv: np.ndarray
    crater: np.ndarray
    sigma_px: np.ndarray
    offset_px: np.ndarray | None = None


@dataclass
class StripFit:
    """Result of :func:`fit_strip`.

    Attributes
    ----------
    R : ndarray, shape (F, 3, 3)
        ``cam_from_world`` rotations.
    C : ndarray, shape (F, 3)
        Camera centres, ME km.
    cov : ndarray, shape (6F, 6F)
        Covariance of ``(phi_0, C_0, phi_1, C_1, ...)``; ``phi`` a small rotation (rad)
        applied on the left of ``R``, ``C`` in km.
    offsets_km : ndarray, shape (M, 3)
        Estimated crater offsets, ME km.
    chi2 : float
        Sum of the squared whitened residuals.
    dof : int
    rms_px : ndarray, shape (F,)
        Reprojection RMS per frame, px.
    n_shared : int
        Craters seen by more than one frame.
    success : bool
    """

    R: np.ndarray
    C: np.ndarray
    cov: np.ndarray
    offsets_km: np.ndarray
    chi2: float
    dof: int
    rms_px: np.ndarray
    n_shared: int
    success: bool

    def position_cov(self, i: int) -> np.ndarray:
        """Position covariance of frame ``i``, km^2, shape (3, 3)."""
        return self.cov[6 * i + 3:6 * i + 6, 6 * i + 3:6 * i + 6]


def fit_strip(frames, X, sigma_xy_km, sigma_h_km, *, baselines=None,
              baseline_sigma_km: float = 0.05, max_nfev: int = 100) -> StripFit:
    """Joint poses of a strip of frames with shared crater offsets and baseline constraints.

    Parameters
    ----------
    frames : sequence of StripFrame
        In orbit order (the baselines join consecutive frames).
    X : array_like, shape (M, 3)
        The craters' catalogue points, ME km (as the single-frame fit uses them, e.g. on the
        rim plane).
    sigma_xy_km, sigma_h_km : float or array_like, shape (M,)
        Catalogue error of each crater: horizontal (each of east, north) and vertical, km.
    baselines : array_like, shape (F - 1, 3), optional
        ``C[i + 1] - C[i]``, ME km, from the trajectory; None: no constraint.
    baseline_sigma_km : float, optional
        Error of each baseline component, km.
    max_nfev : int, optional
        Function evaluations of the optimiser.

    Returns
    -------
    StripFit
    """
    X = np.asarray(X, float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"X must have shape (M, 3), got {X.shape}")
    M = len(X)
    blocks = []
    for k, f in enumerate(frames):
        uv = np.asarray(f.uv, float)
        if f.offset_px is not None:
            if np.shape(f.offset_px) != np.shape(uv):
                raise ValueError(f"frame {k}: offset_px must have shape {np.shape(uv)}")
            uv = uv - np.asarray(f.offset_px, float)
        blocks.append(BlockFrame(f.camera, f.R0, f.C0, uv, f.crater, f.sigma_px))
    table = CraterTable(X, np.broadcast_to(np.asarray(sigma_xy_km, float), (M,)),
                        np.broadcast_to(np.asarray(sigma_h_km, float), (M,)))
    fit = adjust_block(blocks, table, baselines=baselines, baseline_sigma_km=baseline_sigma_km,
                       options=BlockOptions(regional_sigma_xy_km=0.0, orbit=False,
                                            loss="linear", max_nfev=max_nfev))
    return StripFit(R=fit.R, C=fit.C, cov=fit.cov, offsets_km=fit.offsets_km, chi2=fit.chi2,
                    dof=fit.dof, rms_px=fit.rms_px, n_shared=fit.n_shared,
                    success=fit.success)
