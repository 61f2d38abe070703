"""Tie points between overlapping frames: image matching on the corrected images, the DEM's
intersection as their start.

Each pair of frames is matched on stage ``correct``'s images (distortion removed and the
shading normalised to one reference geometry, so frames 25 s apart look alike): OpenCV SIFT
keypoints inside both validity masks, Lowe's ratio test, mutual best matches, then RANSAC on
the fundamental matrix (the relief's parallax between frames 40 km apart at 110 km is
several pixels, more than a homography allows). The inliers are thinned to at most one per
cell of a ``grid`` x ``grid`` grid (the strongest), taken to raw pixels through the
correction's mapping (the camera model's pixels), and started on the DEM along the first
frame's ray (:func:`pipeline.geometry.camera.intersect_dem`); a tie whose start projects into
the second frame more than ``gate_px`` from its match is dropped (the two single-frame poses
disagree there by more than they can).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.block.adjust import TieSet
from pipeline.geometry.camera import Pose, intersect_dem, project_world, rays_world

__all__ = ["TieOptions", "PairMatches", "match_pair", "tie_set"]


@dataclass(frozen=True)
class TieOptions:
    """Options of the tie points."""

    n_features: int = 6000        # SIFT keypoints per image
    ratio: float = 0.8            # Lowe's ratio test
    ransac_px: float = 1.0        # RANSAC threshold on the fundamental matrix, px
    grid: int = 12                # at most one tie per cell of a grid x grid grid
    min_inliers: int = 20         # fewer: the pair gives no ties
    gate_px: float = 15.0         # the DEM start's reprojection in the second frame, px
    sigma_px: float = 0.5         # matching noise per coordinate, px (before estimation)
    sigma_h_km: float = 0.2       # the DEM height's error at a tie point, km
    seed: int = 0                 # OpenCV's RNG for RANSAC


@dataclass(frozen=True)
class PairMatches:
    """The ties of one pair in corrected pixels and how many survived each step."""

    uv_a: np.ndarray
    uv_b: np.ndarray
    n_keypoints: tuple
    n_ratio: int
    n_ransac: int


def _u8(image, mask):
    img = np.asarray(image, float)
    ok = mask & np.isfinite(img)
    if not ok.any():
        return np.zeros(img.shape, np.uint8)
    lo, hi = np.percentile(img[ok], [1, 99])
    out = np.clip((img - lo) / max(hi - lo, 1e-12) * 255, 0, 255)
    return np.where(ok, out, 0).astype(np.uint8)


def match_pair(image_a, image_b, mask_a, mask_b, *, options: TieOptions | None = None
               ) -> PairMatches:
    """SIFT + ratio test + mutual check + fundamental-matrix RANSAC between two images.

    Parameters
    ----------
    image_a, image_b : ndarray, shape (H, W)
        Corrected images.
    mask_a, mask_b : ndarray of bool, shape (H, W)
        Where each is valid.
    options : TieOptions, optional

    Returns
    -------
    PairMatches
        Inlier pairs thinned to the grid, corrected pixels (pixel centres at +0.5).
    """
    import cv2

    opt = options or TieOptions()
    ma, mb = np.asarray(mask_a, bool), np.asarray(mask_b, bool)
    sift = cv2.SIFT_create(nfeatures=opt.n_features)
    ka, da = sift.detectAndCompute(_u8(image_a, ma), ma.astype(np.uint8) * 255)
    kb, db = sift.detectAndCompute(_u8(image_b, mb), mb.astype(np.uint8) * 255)
    empty = PairMatches(np.zeros((0, 2)), np.zeros((0, 2)), (len(ka), len(kb)), 0, 0)
    if da is None or db is None or len(ka) < 8 or len(kb) < 8:
        return empty
    bf = cv2.BFMatcher(cv2.NORM_L2)
    fwd = bf.knnMatch(da, db, k=2)
    back = {m[0].queryIdx: m[0].trainIdx for m in bf.knnMatch(db, da, k=2) if m}
    good = [m[0] for m in fwd if len(m) == 2 and m[0].distance < opt.ratio * m[1].distance
            and back.get(m[0].trainIdx) == m[0].queryIdx]
    if len(good) < max(opt.min_inliers, 8):
        return PairMatches(empty.uv_a, empty.uv_b, empty.n_keypoints, len(good), 0)
    pa = np.array([ka[m.queryIdx].pt for m in good]) + 0.5
    pb = np.array([kb[m.trainIdx].pt for m in good]) + 0.5
    resp = np.array([ka[m.queryIdx].response + kb[m.trainIdx].response for m in good])
    cv2.setRNGSeed(opt.seed)
    _, inl = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, opt.ransac_px, 0.9999, 10000)
    if inl is None:
        return PairMatches(empty.uv_a, empty.uv_b, empty.n_keypoints, len(good), 0)
    k = np.flatnonzero(inl.ravel() > 0)
    n_ransac = len(k)
    if n_ransac < opt.min_inliers:
        return PairMatches(empty.uv_a, empty.uv_b, empty.n_keypoints, len(good), n_ransac)
    h, w = ma.shape
    cell = (np.minimum((pa[k, 1] / h * opt.grid).astype(int), opt.grid - 1) * opt.grid
            + np.minimum((pa[k, 0] / w * opt.grid).astype(int), opt.grid - 1))
    order = np.lexsort((-resp[k], cell))
    first = np.r_[True, cell[order][1:] != cell[order][:-1]]
    sel = k[np.sort(order[first])]
    return PairMatches(pa[sel], pb[sel], (len(ka), len(kb)), len(good), n_ransac)


def tie_set(pairs, cameras, poses, dem, *, options: TieOptions | None = None
            ) -> tuple[TieSet | None, list[dict]]:
    """The block's tie points from matched pairs in raw pixels.

    Parameters
    ----------
    pairs : list of (int, int, ndarray (P, 2), ndarray (P, 2))
        Frame a, frame b and the matches in each frame's raw pixels.
    cameras : list of camera models
    poses : list of (R (3, 3), C (3,))
        The frames' starting poses.
    dem : object
        ``height_km(lat, lon)`` (:class:`pipeline.geometry.dem.Dem`).
    options : TieOptions, optional

    Returns
    -------
    ties : TieSet or None
        None when no pair gave a tie.
    summary : list of dict
        Per pair: ``a``, ``b``, ``n_matched``, ``n_kept`` (after the gate).
    """
    opt = options or TieOptions()
    X0, fr, pt, uv = [], [], [], []
    summary = []
    for a, b, uva, uvb in pairs:
        uva, uvb = np.asarray(uva, float).reshape(-1, 2), np.asarray(uvb, float).reshape(-1, 2)
        n_kept = 0
        if len(uva):
            pose_a = Pose.from_center(*poses[a])
            o, d = rays_world(cameras[a], pose_a, uva)
            G = intersect_dem(o, d, dem)
            proj, front = project_world(cameras[b], Pose.from_center(*poses[b]), G)
            err = np.linalg.norm(proj - uvb, axis=1)
            ok = np.flatnonzero(front & np.all(np.isfinite(G), axis=1) & (err < opt.gate_px))
            base = sum(len(x) for x in X0)
            X0.append(G[ok])
            n = len(ok)
            fr += [a] * n + [b] * n
            pt += list(base + np.arange(n)) * 2
            uv += [uva[ok], uvb[ok]]
            n_kept = n
        summary.append({"a": int(a), "b": int(b), "n_matched": int(len(uva)),
                        "n_kept": int(n_kept)})
    if not X0 or not sum(len(x) for x in X0):
        return None, summary
    X0 = np.concatenate(X0)
    uv = np.concatenate(uv)
    return TieSet(X0, np.array(fr, int), np.array(pt, int), uv,
                  np.full(len(fr), opt.sigma_px), opt.sigma_h_km), summary
