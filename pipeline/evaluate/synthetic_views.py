"""Synthetic orbital views of crater fields with known answers, for tests and benchmarks of
identification and resection (geometry only; rendered images are :mod:`pipeline.simulate.simulate`).

A view is an ideal pinhole at some altitude above the reference sphere (``R_MOON_KM``) looking
roughly at nadir; crater centres are points on the sphere (plus a height); detections are
their exact projections plus Gaussian noise, with some missing and some spurious ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz

__all__ = [
    "nadir_rotation",
    "view_pose",
    "random_crater_field",
    "intrinsics",
    "SyntheticView",
    "synthetic_view",
    "perturb_pose",
]


def intrinsics(f_px: float, width: int, height: int) -> np.ndarray:
    """Intrinsic matrix of a square-pixel pinhole with its principal point at the centre."""
    return np.array([[f_px, 0.0, width / 2.0], [0.0, f_px, height / 2.0], [0.0, 0.0, 1.0]])


def nadir_rotation(center_km, *, yaw_deg: float = 0.0) -> np.ndarray:
    """``cam_from_world`` rotation of a camera at ``center_km`` looking at the Moon's centre.

    Camera +z towards the centre, +y (down in the image) towards the south, rotated by
    ``yaw_deg`` about the boresight. Returns shape (3, 3).
    """
    c = np.asarray(center_km, dtype=float)
    z = -c / np.linalg.norm(c)
    north = np.array([0.0, 0.0, 1.0])
    e = np.cross(north, -z)
    if np.linalg.norm(e) < 1e-9:
        e = np.array([0.0, 1.0, 0.0])
    e /= np.linalg.norm(e)
    n = np.cross(-z, e)
    x, y = e, -n  # right = east, down = south
    R0 = np.stack([x, y, z])
    return Rotation.from_rotvec(np.radians(yaw_deg) * np.array([0, 0, 1.0])).as_matrix() @ R0


def view_pose(lat_deg: float, lon_deg: float, alt_km: float, *, yaw_deg: float = 0.0,
              tilt_deg=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A camera above (lat, lon) at ``alt_km``, yawed and tilted (rotations about camera x, y).

    Returns ``R`` (3, 3) ``cam_from_world`` and the centre ``C`` (3,) km.
    """
    C = latlon_to_xyz(lat_deg, lon_deg, alt_km)
    R = nadir_rotation(C, yaw_deg=yaw_deg)
    tilt = Rotation.from_euler("xy", tilt_deg, degrees=True).as_matrix()
    return tilt @ R, C


def random_crater_field(n: int, lat_deg: float, lon_deg: float, radius_km: float, *,
                        d_min_km: float = 3.0, d_max_km: float = 60.0, slope: float = 1.8,
                        h_sigma_km: float = 1.0, rng) -> tuple[np.ndarray, np.ndarray]:
    """Random crater centres in a spherical cap, with a power-law size distribution.

    Parameters
    ----------
    n : int
        Number of craters.
    lat_deg, lon_deg, radius_km : float
        Centre and great-circle radius of the cap.
    d_min_km, d_max_km, slope : float
        Diameters follow ``N(>D) ~ D^-slope`` between the bounds.
    h_sigma_km : float
        Standard deviation of the centre heights above the sphere.
    rng : numpy.random.Generator

    Returns
    -------
    xyz_km : ndarray (n, 3)
    diameter_km : ndarray (n,)
    """
    c = latlon_to_xyz(lat_deg, lon_deg, 0.0) / R_MOON_KM
    a = np.cross([0.0, 0.0, 1.0], c)
    a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-9 else np.array([1.0, 0, 0])
    b = np.cross(c, a)
    th_max = radius_km / R_MOON_KM
    cos_th = 1 - rng.uniform(0, 1, n) * (1 - np.cos(th_max))
    th = np.arccos(cos_th)
    ph = rng.uniform(0, 2 * np.pi, n)
    u = (np.cos(th)[:, None] * c + np.sin(th)[:, None]
         * (np.cos(ph)[:, None] * a + np.sin(ph)[:, None] * b))
    h = rng.normal(0, h_sigma_km, n)
    xyz = u * (R_MOON_KM + h)[:, None]
    q = rng.uniform(0, 1, n)
    lo, hi = d_min_km ** -slope, d_max_km ** -slope
    d = (lo - q * (lo - hi)) ** (-1 / slope)
    return xyz, d


@dataclass
class SyntheticView:
    """A synthetic view: true pose, intrinsics, detections and their truth.

    Attributes
    ----------
    K : (3, 3); width, height : int
    R, C : true ``cam_from_world`` rotation and camera centre (km)
    uv : (M, 2) detections (noisy), diameter_px : (M,)
    truth : (M,) int, index of the catalogue crater of each detection, -1 for a spurious one
    sigma_px : float, noise per coordinate
    visible : (V,) int, catalogue craters inside the image
    """

    K: np.ndarray
    width: int
    height: int
    R: np.ndarray
    C: np.ndarray
    uv: np.ndarray
    diameter_px: np.ndarray
    truth: np.ndarray
    sigma_px: float
    visible: np.ndarray

    @property
    def t(self) -> np.ndarray:
        return -self.R @ self.C


def synthetic_view(cat_xyz, cat_d_km, R, C, K, *, width: int, height: int,
                   sigma_px: float = 1.0, p_detect: float = 0.85, n_spurious: int = 3,
                   min_diameter_px: float = 8.0, diameter_sigma: float = 0.08,
                   rng) -> SyntheticView:
    """Detections of catalogue craters in a view: projected, noisy, some missed, some false.

    Parameters
    ----------
    cat_xyz : (N, 3) km; cat_d_km : (N,)
        The catalogue.
    R, C : (3, 3), (3,)
        True pose.
    K : (3, 3); width, height : int
    sigma_px : float
        Gaussian noise of each centre coordinate, pixels.
    p_detect : float
        Probability that a visible crater is detected.
    n_spurious : int
        Number of false detections, uniformly placed.
    min_diameter_px : float
        Craters smaller than this on the image are not detected.
    diameter_sigma : float
        Relative noise of the detected diameters.
    rng : numpy.random.Generator
    """
    X = np.asarray(cat_xyz, float)
    t = -R @ C
    Xc = X @ R.T + t
    z = Xc[:, 2]
    uv = (Xc[:, :2] / z[:, None]) @ K[:2, :2].T + K[:2, 2]
    # visibility: in front, inside the image, on the near side of the sphere
    n_out = X / np.linalg.norm(X, axis=1, keepdims=True)
    facing = np.einsum("ij,ij->i", n_out, C - X) > 0
    inside = (z > 0) & facing & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) \
        & (uv[:, 1] < height)
    d_px = np.asarray(cat_d_km, float) * K[0, 0] / np.where(z > 0, z, np.inf)
    visible = np.flatnonzero(inside)
    det = visible[(d_px[visible] >= min_diameter_px) & (rng.uniform(size=len(visible)) < p_detect)]
    uv_d = uv[det] + rng.normal(0, sigma_px, (len(det), 2))
    dd = d_px[det] * np.exp(rng.normal(0, diameter_sigma, len(det)))
    sp_uv = rng.uniform([0, 0], [width, height], (n_spurious, 2))
    sp_d = np.exp(rng.uniform(np.log(min_diameter_px), np.log(max(4 * min_diameter_px, 40)),
                              n_spurious))
    order = rng.permutation(len(det) + n_spurious)
    return SyntheticView(
        K=K, width=width, height=height, R=R, C=C,
        uv=np.r_[uv_d, sp_uv][order], diameter_px=np.r_[dd, sp_d][order],
        truth=np.r_[det, -np.ones(n_spurious, int)][order], sigma_px=sigma_px,
        visible=visible,
    )


def perturb_pose(R, C, *, position_sigma_km: float, attitude_sigma_deg: float,
                 rng) -> tuple[np.ndarray, np.ndarray]:
    """A prior drawn around the truth: ``C + N(0, s^2 I)``, ``Exp(N(0, a^2 I)) R``."""
    dC = rng.normal(0, position_sigma_km, 3)
    phi = np.radians(rng.normal(0, attitude_sigma_deg, 3))
    return Rotation.from_rotvec(phi).as_matrix() @ R, np.asarray(C, float) + dC
