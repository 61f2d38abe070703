"""Inputs shared by the ``identify`` and ``resect`` stages: detections as ideal pinhole
pixels, the catalogue near the prior's footprint, the detection noise model, CSV I/O."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.camera import camera_from_sidecar, intersect_sphere
from pipeline.errors import InputError, StageError
from pipeline.selenography import R_MOON_KM

CRATER_COLUMNS = ("u_px", "v_px", "diameter_px")
MATCH_COLUMNS = ("detection", "catalogue_id", "inlier")


@dataclass
class Detections:
    """Detections of one image: raw pixels, ideal pinhole pixels, diameters (px)."""

    uv_raw: np.ndarray
    uv: np.ndarray
    diameter_px: np.ndarray

    def __len__(self) -> int:
        return len(self.uv)


def read_craters(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``craters.csv`` of the detect stage -> centres (N, 2) raw px and diameters (N,) px."""
    try:
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            rows = list(reader)
    except OSError as exc:
        raise StageError(f"{path}: cannot read ({exc.strerror})") from None
    if rows and not all(c in header for c in CRATER_COLUMNS):
        raise StageError(f"{path}: needs the columns {', '.join(CRATER_COLUMNS)}")
    if not rows:
        return np.zeros((0, 2)), np.zeros(0)
    iu, iv, idia = (header.index(c) for c in ("u_px", "v_px", "diameter_px"))
    try:
        uv = np.array([[float(r[iu]), float(r[iv])] for r in rows]).reshape(-1, 2)
        d = np.array([float(r[idia]) for r in rows]).reshape(-1)
    except (ValueError, IndexError):
        raise StageError(f"{path}: a row without numbers in u_px, v_px, diameter_px") from None
    return uv, d


def camera_of(ctx):
    """The camera model of the image's sidecar."""
    return camera_from_sidecar(ctx.sidecar.camera, path=ctx.meta_path)


def ideal_intrinsics(camera) -> np.ndarray:
    """The ideal pinhole ``K`` resection works in: the camera's own when it has one, else the
    zero-skew linearisation of its projection at the boresight (e.g. the Apollo Metric camera).

    Any such K is valid: detections are mapped to it through the camera's own ``unproject``.
    """
    K = getattr(camera, "K", None)
    if K is not None:
        return np.asarray(K, dtype=float)
    h = 1e-4
    pts = np.array([[0, 0, 1.0], [h, 0, 1.0], [-h, 0, 1.0], [0, h, 1.0], [0, -h, 1.0]])
    uv = np.asarray(camera.project(pts), dtype=float)
    fx = (uv[1, 0] - uv[2, 0]) / (2 * h)
    fy = (uv[3, 1] - uv[4, 1]) / (2 * h)
    if not (np.isfinite(fx) and np.isfinite(fy) and fx > 0 and fy > 0):
        raise StageError(f"camera model {type(camera).__name__}: no usable pinhole K")
    return np.array([[fx, 0.0, uv[0, 0]], [0.0, fy, uv[0, 1]], [0.0, 0.0, 1.0]])


def detections_of(ctx, camera, K) -> Detections:
    """Detections of the upstream ``detect`` stage, undistorted to ideal pixels of ``K``."""
    uv_raw, d = read_craters(ctx.inputs["detect"] / "craters.csv")
    if len(uv_raw) == 0:
        return Detections(uv_raw, uv_raw.copy(), d)
    rays = camera.unproject(uv_raw)
    xy = rays[:, :2] / rays[:, 2:3]
    uv = xy @ K[:2, :2].T + K[:2, 2]
    ok = np.all(np.isfinite(uv), axis=1)
    if not ok.all():
        uv[~ok] = -1e9  # far away: never matched
    return Detections(uv_raw, uv, d)


def sigma_model(diameter_px: np.ndarray, *, sigma_px: float, sigma_rel: float,
                uv_px: np.ndarray | None = None, width: float = 0.0, height: float = 0.0,
                border_rel: float = 0.0, border_radii: float = 0.0) -> np.ndarray:
    """Centre noise per coordinate of each detection, px: ``hypot(sigma_px, rel * D_px)``,
    times ``1 + border_rel * max(0, border_radii - m)^2`` near the image border, ``m`` the
    distance of the detected centre ``uv_px`` (raw pixels, shape (N, 2)) from the nearest
    edge of the ``width`` x ``height`` image in detected radii (a rim cut by or close to the
    border is fitted on part of its rays: measured, docs/resect.md)."""
    d = np.asarray(diameter_px, dtype=float)
    sig = np.hypot(sigma_px, sigma_rel * d)
    if uv_px is None or border_rel <= 0 or border_radii <= 0:
        return sig
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    if len(uv) != len(d):
        raise ValueError(f"uv_px must be ({len(d)}, 2), got {uv.shape}")
    edge = np.min(np.c_[uv[:, 0], uv[:, 1], width - uv[:, 0], height - uv[:, 1]], axis=1)
    m = edge / np.maximum(d / 2, 1e-6)
    return sig * (1.0 + border_rel * np.maximum(0.0, border_radii - m) ** 2)


def catalogue_near(cat, center_km: np.ndarray, *, reach_km: float,
                   min_diameter_km: float = 0.0) -> np.ndarray:
    """Rows of the catalogue within ``reach_km`` (great circle) of the sub-camera point."""
    up = np.asarray(center_km, float) / np.linalg.norm(center_km)
    xyz = cat.xyz_km
    cosang = xyz @ up / np.linalg.norm(xyz, axis=1)
    ok = cosang >= np.cos(min(reach_km / R_MOON_KM, np.pi))
    ok &= np.asarray(cat.column("diameter_km"), float) >= min_diameter_km
    return np.flatnonzero(ok)


def footprint_reach_km(center_km, K, width: int, height: int, *, extra_km: float,
                       cam_from_world=None, tilt_deg: float = 0.0) -> float:
    """Ground distance from the sub-camera point to the image's farthest edge, plus margins, km.

    Parameters
    ----------
    center_km : (3,) camera centre, ME km; K : (3, 3); width, height : int
    extra_km : float
        Added to the distance (the position prior's uncertainty).
    cam_from_world : (3, 3), optional
        The camera's attitude (the prior's in tracking mode). The corners and edge midpoints
        are cast onto the sphere at that attitude: a view tilted off nadir reaches farther on
        its far side than a nadir one (a ray that misses the sphere counts as reaching the
        horizon). Without it, a nadir view tilted by up to ``tilt_deg`` in any direction.
    tilt_deg : float, optional

    Returns
    -------
    float
        1.5 x that distance (the attitude's and the relief's margin) + ``extra_km``.
    """
    C = np.asarray(center_km, float)
    rc = float(np.linalg.norm(C))
    alt = max(rc - R_MOON_KM, 1.0)
    horizon = R_MOON_KM * math.acos(min(R_MOON_KM / max(rc, R_MOON_KM + 1.0), 1.0))
    if cam_from_world is None:
        half = np.arctan(np.hypot(width, height) / 2.0 / K[0, 0]) + np.radians(tilt_deg)
        return min(alt * np.tan(min(half, np.radians(80.0))), horizon) * 1.5 + extra_km
    u = np.array([0.0, width / 2.0, width, width, width, width / 2.0, 0.0, 0.0])
    v = np.array([0.0, 0.0, 0.0, height / 2.0, height, height, height, height / 2.0])
    d = (np.asarray(cam_from_world, float).T @ np.linalg.solve(
        K, np.vstack([u, v, np.ones_like(u)]))).T
    X = intersect_sphere(np.broadcast_to(C, d.shape), d)  # NaN where a ray misses
    ang = np.arccos(np.clip(X @ C / (np.linalg.norm(X, axis=1) * rc), -1.0, 1.0))
    dist = np.where(np.isfinite(ang), R_MOON_KM * ang, horizon)
    return float(np.max(dist)) * 1.5 + extra_km


def write_matches(path: Path, det: np.ndarray, ids: np.ndarray, inlier: np.ndarray,
                  extra: dict[str, np.ndarray] | None = None) -> None:
    """``matches.csv``: ``detection, catalogue_id, inlier`` and extra numeric columns."""
    extra = extra or {}
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*MATCH_COLUMNS, *extra])
        for k in range(len(det)):
            w.writerow([int(det[k]), ids[k], int(bool(inlier[k])),
                        *(f"{float(v[k]):.4f}" for v in extra.values())])


def read_matches(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``matches.csv`` -> detection rows (M,), catalogue ids (M,), inlier flags (M,)."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise StageError(f"{path}: cannot read ({exc.strerror})") from None
    det = np.array([int(r["detection"]) for r in rows], dtype=int)
    ids = np.array([r["catalogue_id"] for r in rows], dtype=object)
    inl = np.array([r["inlier"] in ("1", "true", "True") for r in rows], dtype=bool)
    return det, ids, inl


def require_prior(ctx):
    """The sidecar's prior, refused when its frame is not MOON_ME."""
    prior = ctx.sidecar.prior
    if prior.frame != "MOON_ME":
        raise InputError(ctx.meta_path, f"prior.frame is {prior.frame!r}, expected MOON_ME")
    return prior
