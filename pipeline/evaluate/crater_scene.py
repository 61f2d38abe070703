"""Small synthetic shaded crater scenes with known craters, for tests and benchmarks of detect.

A flat plain (optionally rough) with craters of
:func:`pipeline.simulate.crater_profile.crater_profile` shapes at known (u, v, D) in pixels,
lit by a Sun at a given azimuth (in the image, as in :mod:`pipeline.detect.crater_detection`)
and elevation: Lambert shading with cast shadows, then
Gaussian blur (point spread) and noise. It is a plane-parallel image (1 px = 1 ground unit),
independent of the camera and simulator code, so the detector can be tested on its own.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from pipeline.simulate.crater_profile import crater_profile

__all__ = ["crater_scene", "random_craters"]


def random_craters(shape, n: int, *, min_diameter_px: float, max_diameter_px: float,
                   rng: np.random.Generator, slope: float = 1.5,
                   min_separation: float = 1.1, margin_px: float = 0.0) -> np.ndarray:
    """Random non-overlapping craters, diameters from a power law.

    Parameters
    ----------
    shape : tuple of int
        (H, W).
    n : int
        Number wanted (fewer when they do not fit).
    min_diameter_px, max_diameter_px : float
    rng : numpy.random.Generator
    slope : float, optional
        Cumulative power-law exponent of the diameters.
    min_separation : float, optional
        Centres at least this times the sum of the radii apart.
    margin_px : float, optional
        Extra distance of rims from the image edge.

    Returns
    -------
    ndarray, shape (M, 3)
        (u, v, diameter_px), largest first.
    """
    h, w = int(shape[0]), int(shape[1])
    lo, hi = min_diameter_px ** -slope, max_diameter_px ** -slope
    d = (lo - rng.uniform(size=20 * n) * (lo - hi)) ** (-1.0 / slope)
    d = np.sort(d)[::-1]
    out: list[tuple[float, float, float]] = []
    for di in d:
        if len(out) >= n:
            break
        r = di / 2.0
        for _ in range(20):
            u = rng.uniform(r + margin_px, w - r - margin_px) if w > 2 * (r + margin_px) else -1
            v = rng.uniform(r + margin_px, h - r - margin_px) if h > 2 * (r + margin_px) else -1
            if u < 0 or v < 0:
                break
            if all(math.hypot(u - a, v - b) > min_separation * (r + c / 2.0) for a, b, c in out):
                out.append((u, v, di))
                break
    return np.array(out, float).reshape(-1, 3)


def crater_scene(shape, craters, *, sun_azimuth_deg: float, sun_elevation_deg: float,
                 roughness: float = 0.0, blur_px: float = 0.7, noise: float = 0.01,
                 albedo_variation: float = 0.0, seed: int = 0,
                 depth_ratio: float = 0.18) -> np.ndarray:
    """Render a plain with craters.

    Parameters
    ----------
    shape : tuple of int
        (H, W).
    craters : array_like, shape (N, 3)
        (u, v, diameter_px), CONVENTIONS pixel coordinates.
    sun_azimuth_deg, sun_elevation_deg : float
        Sun direction in the image (``atan2(dv, du)`` towards the Sun) and elevation, degrees.
    roughness : float, optional
        Standard deviation of a smooth random height field, px (0: flat plain).
    blur_px : float, optional
        Gaussian point-spread sigma, px.
    noise : float, optional
        Gaussian noise sigma, in units of the flat plain's brightness.
    albedo_variation : float, optional
        Relative standard deviation of a smooth albedo field.
    seed : int, optional
    depth_ratio : float, optional
        Depth / diameter of the craters.

    Returns
    -------
    ndarray, shape (H, W), float32
        Brightness, about 1 on the plain.
    """
    h, w = int(shape[0]), int(shape[1])
    cr = np.asarray(craters, float).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    uu, vv = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    z = np.zeros((h, w))
    for u, v, d in cr:
        r = d / 2.0
        x0, x1 = max(int(u - 3 * r), 0), min(int(u + 3 * r) + 2, w)
        y0, y1 = max(int(v - 3 * r), 0), min(int(v + 3 * r) + 2, h)
        rho = np.hypot(uu[y0:y1, x0:x1] - u, vv[y0:y1, x0:x1] - v) / r
        z[y0:y1, x0:x1] += crater_profile(rho, diameter_km=d / 1000.0, depth_km=depth_ratio * d)
    if roughness > 0:
        f = rng.standard_normal((h, w))
        f = cv2.GaussianBlur(f, (0, 0), 6.0) + 0.5 * cv2.GaussianBlur(rng.standard_normal((h, w)),
                                                                       (0, 0), 2.0)
        z += roughness * f / max(f.std(), 1e-9)
    gy, gx = np.gradient(z)
    az, el = math.radians(sun_azimuth_deg), math.radians(sun_elevation_deg)
    sun = np.array([math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)])
    nrm = np.stack([-gx, -gy, np.ones_like(z)], -1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    shade = np.clip(nrm @ sun, 0.0, None) / sun[2]
    lit = _cast_shadows(z, az, el)
    img = shade * lit
    if albedo_variation > 0:
        a = cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), 20.0)
        img = img * (1.0 + albedo_variation * a / max(a.std(), 1e-9))
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    img = img + noise * rng.standard_normal((h, w))
    return img.astype(np.float32)


def _cast_shadows(z, az, el, step: float = 0.5):
    """True where lit: march from each pixel towards the Sun over the height field."""
    h, w = z.shape
    lit = np.ones((h, w), bool)
    tan_el = math.tan(el)
    rel = float(z.max() - z.min())
    if rel <= 0:
        return lit
    max_d = rel / tan_el + 1.0
    zf = z.astype(np.float32)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    for t in np.arange(step, max_d, step):
        xs = uu + np.float32(t * math.cos(az))
        ys = vv + np.float32(t * math.sin(az))
        zz = cv2.remap(zf, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        lit &= zz <= zf + t * tan_el
    return lit
