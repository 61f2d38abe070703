"""Simulated pushbroom strips with truth: orbit, attitude jitter, a time per line.

A strip is a :class:`~pipeline.geometry.linescan.LineScanCamera` flown on a circular orbit
over the sphere, nadir pointing with a detector across track, whose attitude carries a
jitter (sums of sinusoids about the three axes) that the navigation does not know. The
navigation's camera (:func:`navigation_camera`) is the same orbit and attitude without the
jitter and with errors that are low-order polynomials in time (an offset and a rate of the
position and of the attitude), drawn from their prior sigmas: the corrections that take it back
to the truth are then exactly of the form a line-scan resection estimates
(:mod:`pipeline.resect.linescan_resection`). Ground points (crater centres, with heights) and
their true pixels come from :func:`strip_points`.

Only geometry is simulated (points and their pixels), not a rendered image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.geometry.linescan import (
    LineScanCamera,
    LineScanDetector,
    PositionCache,
    RotationCache,
)
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz

__all__ = ["PushbroomScene", "simulate_strip", "navigation_camera", "strip_points"]

GM_MOON_KM3_S2 = 4902.800066  # km^3 / s^2 (GRAIL)


@dataclass(frozen=True)
class PushbroomScene:
    """One simulated strip.

    Parameters
    ----------
    altitude_km : float
        Circular orbit above the sphere, km.
    lat_deg, lon_deg : float
        Sub-spacecraft point at the strip's middle line, deg.
    heading_deg : float
        Flight direction at the middle line, deg east of north.
    width, height : int
        Samples and lines.
    focal_length_mm, pixel_pitch_mm : float
    line_rate_s : float or None
        Seconds per line; None gives square ground pixels at nadir.
    jitter_urad : float
        Amplitude of each jitter sinusoid, microradians.
    jitter_hz : tuple of float
        Their frequencies, Hz (one per axis and frequency, random phases).
    records_per_s : float
        SPICE-table records per second (enough to follow the jitter).
    seed : int
    """

    altitude_km: float = 50.0
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    heading_deg: float = 0.0
    width: int = 1024
    height: int = 4096
    focal_length_mm: float = 700.0
    pixel_pitch_mm: float = 0.007
    line_rate_s: float | None = None
    jitter_urad: float = 0.5
    jitter_hz: tuple[float, ...] = (7.0, 19.0)
    records_per_s: float = 400.0
    seed: int = 0

    def __post_init__(self):
        if not (0 < self.altitude_km < 1e5 and self.width > 0 and self.height > 0):
            raise ValueError("altitude_km, width and height must be positive")
        if not (self.focal_length_mm > 0 and self.pixel_pitch_mm > 0):
            raise ValueError("focal_length_mm and pixel_pitch_mm must be positive")


def _orbit(scene: PushbroomScene):
    r = R_MOON_KM + scene.altitude_km
    omega = np.sqrt(GM_MOON_KM3_S2 / r**3)
    a = latlon_to_xyz(scene.lat_deg, scene.lon_deg, 0.0).reshape(3)
    a /= np.linalg.norm(a)
    east = np.cross([0.0, 0.0, 1.0], a)
    east = east / np.linalg.norm(east) if np.linalg.norm(east) > 1e-12 else np.array([0, 1.0, 0])
    north = np.cross(a, east)
    h = np.radians(scene.heading_deg)
    b = np.cos(h) * north + np.sin(h) * east  # flight direction at the middle
    return r, omega, a, b


def _line_rate(scene: PushbroomScene, r: float, omega: float) -> float:
    if scene.line_rate_s is not None:
        return float(scene.line_rate_s)
    gsd = scene.altitude_km * scene.pixel_pitch_mm / scene.focal_length_mm
    return gsd / (R_MOON_KM * omega)


def _nadir_quaternions(pos, a, b):
    """Instrument frame: z to nadir, y along the orbit normal (samples), x = y x z (flight)."""
    normal = np.cross(a, b)
    mats = []
    for p in pos:
        z = -p / np.linalg.norm(p)
        y = normal - np.dot(normal, z) * z
        y /= np.linalg.norm(y)
        mats.append(np.array([np.cross(y, z), y, z]))
    return np.array(mats)


def simulate_strip(scene: PushbroomScene) -> LineScanCamera:
    """The true camera of a strip: orbit, nadir attitude with jitter, time per line.

    Returns
    -------
    LineScanCamera
        ``et_start = 0`` (J2000 = MOON_ME: the body rotation is the identity); the tables
        cover the strip and a margin of 5 % each way.
    """
    r, omega, a, b = _orbit(scene)
    rate = _line_rate(scene, r, omega)
    duration = scene.height * rate
    margin = 0.05 * duration + 0.01
    n_rec = max(int(np.ceil((duration + 2 * margin) * scene.records_per_s)) + 1, 4)
    t = np.linspace(-margin, duration + margin, n_rec)
    ang = omega * (t - 0.5 * duration)
    pos = r * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)
    vel = r * omega * (-np.sin(ang)[:, None] * a + np.cos(ang)[:, None] * b)
    mats = _nadir_quaternions(pos, a, b)
    rng = np.random.default_rng(scene.seed)
    jitter = np.zeros((t.size, 3))
    for f in scene.jitter_hz:
        phase = rng.uniform(0, 2 * np.pi, size=3)
        jitter += scene.jitter_urad * 1e-6 * np.sin(2 * np.pi * f * t[:, None] + phase)
    mats = Rotation.from_rotvec(jitter).as_matrix() @ mats
    return _camera(scene, t, pos, vel, mats, rate)


def _camera(scene, t, pos, vel, mats, rate) -> LineScanCamera:
    q = Rotation.from_matrix(mats).as_quat()[:, [3, 0, 1, 2]]
    det = LineScanDetector(focal_length_mm=scene.focal_length_mm,
                           transx=(0.0, 0.0, scene.pixel_pitch_mm),
                           transy=(0.0, scene.pixel_pitch_mm, 0.0),
                           boresight_sample=scene.width / 2 + 0.5)
    body = RotationCache(et=[t[0], t[-1]], quaternions=[[1.0, 0, 0, 0]] * 2)
    return LineScanCamera(width=scene.width, height=scene.height, detector=det, et_start=0.0,
                          line_rate_s=rate,
                          position=PositionCache(et=t, position_km=pos, velocity_km_s=vel,
                                                 kind="hermite"),
                          pointing=RotationCache(et=t, quaternions=q), body=body,
                          name="simulated pushbroom")


def navigation_camera(scene: PushbroomScene, *, position_sigma_km: float,
                      attitude_sigma_rad: float, degree: int = 1, seed: int = 0):
    """The navigation's camera: no jitter, polynomial position and attitude errors.

    Each coefficient of the errors (offset, rate, ... in ``tau``, -1..1 over the strip; per
    axis) is drawn from N(0, sigma^2) with ``numpy.random.default_rng(seed)``.

    Returns
    -------
    camera : LineScanCamera
        Whose tables carry the errors.
    position_km, attitude_rad : ndarray, shape (degree + 1, 3)
        The corrections that take it back to the jitter-free truth (the errors' negatives),
        in the parameterisation of ``LineScanCamera.with_corrections``.
    """
    rng = np.random.default_rng(seed)
    dp = rng.normal(0.0, position_sigma_km, size=(degree + 1, 3))
    da = rng.normal(0.0, attitude_sigma_rad, size=(degree + 1, 3))
    r, omega, a, b = _orbit(scene)
    rate = _line_rate(scene, r, omega)
    duration = scene.height * rate
    margin = 0.05 * duration + 0.01
    n_rec = max(int(np.ceil((duration + 2 * margin) * scene.records_per_s)) + 1, 4)
    t = np.linspace(-margin, duration + margin, n_rec)
    ang = omega * (t - 0.5 * duration)
    pos = r * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)
    vel = r * omega * (-np.sin(ang)[:, None] * a + np.cos(ang)[:, None] * b)
    mats = _nadir_quaternions(pos, a, b)
    tau = (t - 0.5 * duration) / (0.5 * duration)
    powers = tau[:, None] ** np.arange(degree + 1)
    pos = pos + powers @ dp
    # d/dt of the position error: the table's velocities stay consistent with its positions
    dpowers = np.zeros_like(powers)
    dpowers[:, 1:] = np.arange(1, degree + 1) * tau[:, None] ** np.arange(degree)
    vel = vel + (dpowers @ dp) / (0.5 * duration)
    mats = Rotation.from_rotvec(powers @ da).as_matrix() @ mats
    cam = _camera(scene, t, pos, vel, mats, rate)
    return cam, -dp, -da


def strip_points(camera: LineScanCamera, n: int, *, seed: int = 0,
                 height_range_km: tuple[float, float] = (-1.0, 1.0), margin_px: float = 2.0):
    """Ground points spread over a strip and their true pixels.

    Parameters
    ----------
    camera : LineScanCamera
        The true camera.
    n : int
        Points.
    seed : int
    height_range_km : (float, float)
        Heights drawn uniformly, km above the sphere.
    margin_px : float
        Kept this far inside the image.

    Returns
    -------
    X : ndarray, shape (n, 3)
        MOON_ME km.
    uv : ndarray, shape (n, 2)
        Their pixels in the true camera.
    """
    rng = np.random.default_rng(seed)
    uv0 = rng.uniform([margin_px, margin_px],
                      [camera.width - margin_px, camera.height - margin_px], size=(n, 2))
    h = rng.uniform(*height_range_km, size=n)
    o, d = camera.rays_world(uv0)
    # the point of each pixel's ray at its height: |o + s d| = R + h
    b = np.sum(o * d, axis=1)
    c = np.sum(o * o, axis=1) - (R_MOON_KM + h) ** 2
    s = -b - np.sqrt(b * b - c)
    X = o + s[:, None] * d
    uv, ok = camera.ground_to_image(X)
    if not ok.all():
        raise ValueError("a simulated point did not project back into the strip")
    return X, uv
