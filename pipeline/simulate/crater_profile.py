"""Crater topography: radial profiles, depth/diameter laws and a size-frequency sampler.

A crater is a radially symmetric height change added to the pre-impact surface (the LOLA
DEM): a bowl (parabolic for simple craters, flat-floored with a central peak for complex
ones), a raised rim and an ejecta blanket that falls off as ``r^-3`` (McGetchin et al. 1973)
and tapers smoothly to zero between 1.5 and ``EJECTA_END`` (3) crater radii.

Depths follow one of two laws (``depth_mode``):

``"fresh"``
    Pike (1977): ``d = 0.196 D^1.010`` (simple, D < 15 km), ``d = 1.044 D^0.301`` (complex).
``"population"``
    The depth/diameter ratios of the Wu et al. (2022) catalogue (LU1319381; medians of the
    90-120E 30-60N tile, 21009 craters): median ``d/D = 0.075`` for D <= 15 km, falling as
    ``(D / 15)^-0.35`` above, log-normal scatter ``sigma_ln = 0.42`` (from the inter-quartile
    range), capped by the fresh law. The scatter is drawn from a generator seeded by the
    crater's id, so a crater has the same depth in every image.

References
----------
Pike, R. J. (1977), Size-dependence in the shape of fresh impact craters on the Moon.
McGetchin, T. R. et al. (1973), Radial thickness variation in impact crater ejecta, EPSL 20.
Wu, B. et al. (2022), A global analysis of crater depth/diameter ratios on the Moon, GRL 49.
Neukum, G. et al. (2001), Cratering records in the inner solar system.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache

import numpy as np
from scipy.special import i0e

SIMPLE_COMPLEX_KM = 15.0
EJECTA_END = 3.0          # ejecta reaches zero at this many crater radii
POP_MEDIAN_DD = 0.075     # Wu et al. 2022 tile, D <= 15 km
POP_SLOPE = -0.35         # d/D ~ (D/15)^POP_SLOPE above 15 km
POP_SIGMA_LN = 0.42
RIM_FRACTION = 0.2        # rim height / depth (Pike 1977: 0.18 simple, ~0.2-0.3 complex)


def fresh_depth_km(diameter_km):
    """Rim-to-floor depth of a fresh crater (Pike 1977), km.

    Parameters
    ----------
    diameter_km : array_like
        Rim diameter, km.

    Returns
    -------
    ndarray
        Depth, km.
    """
    d = np.asarray(diameter_km, dtype=float)
    return np.where(d < SIMPLE_COMPLEX_KM, 0.196 * d**1.010, 1.044 * d**0.301)


def population_depth_ratio(diameter_km):
    """Median depth/diameter ratio of the lunar crater population (Wu et al. 2022 tile).

    Parameters
    ----------
    diameter_km : array_like

    Returns
    -------
    ndarray
        Median d/D, dimensionless.
    """
    d = np.asarray(diameter_km, dtype=float)
    ratio = POP_MEDIAN_DD * np.where(d > SIMPLE_COMPLEX_KM, (d / SIMPLE_COMPLEX_KM) ** POP_SLOPE,
                                     1.0)
    return np.minimum(ratio, fresh_depth_km(d) / np.maximum(d, 1e-9))


def _id_seed(crater_id, seed: int) -> int:
    digest = hashlib.sha256(f"{seed}:{crater_id}".encode()).digest()
    return int.from_bytes(digest[:8], "little")


def crater_depth_km(diameter_km, *, crater_ids=None, mode: str = "population", seed: int = 0):
    """Depth of each crater, km, by the law ``mode`` (see the module docstring).

    Parameters
    ----------
    diameter_km : array_like, shape (N,)
    crater_ids : sequence of str, optional
        Ids that seed each crater's scatter (population mode); without them the median.
    mode : {"population", "fresh", "median"}
    seed : int, optional
        Mixed into each crater's seed.

    Returns
    -------
    ndarray, shape (N,)
    """
    d = np.atleast_1d(np.asarray(diameter_km, dtype=float))
    if mode == "fresh":
        return fresh_depth_km(d)
    if mode not in ("population", "median"):
        raise ValueError(f"unknown depth mode {mode!r}")
    ratio = population_depth_ratio(d)
    if mode == "population" and crater_ids is not None:
        if len(crater_ids) != d.size:
            raise ValueError(f"{len(crater_ids)} ids for {d.size} diameters")
        z = np.array([np.random.default_rng(_id_seed(c, seed)).standard_normal()
                      for c in crater_ids])
        ratio = ratio * np.exp(POP_SIGMA_LN * np.clip(z, -2.5, 2.5))
        ratio = np.minimum(ratio, fresh_depth_km(d) / d)
    return ratio * d


def crater_profile(r_norm, *, diameter_km: float, depth_km: float,
                   rim_km: float | None = None):
    """Height change of a crater against the pre-impact surface, as a function of radius.

    Parameters
    ----------
    r_norm : array_like
        Distance from the crater centre in crater radii (D / 2).
    diameter_km : float
        Rim diameter, km (chooses simple or complex morphology).
    depth_km : float
        Rim-crest to floor depth, km.
    rim_km : float, optional
        Rim height above the surroundings, km; default ``RIM_FRACTION * depth_km``.

    Returns
    -------
    ndarray
        Height change, km (negative in the bowl), same shape as ``r_norm``.
    """
    r = np.abs(np.asarray(r_norm, dtype=float))
    rim = RIM_FRACTION * depth_km if rim_km is None else float(rim_km)
    floor = rim - depth_km
    if diameter_km < SIMPLE_COMPLEX_KM:
        r_floor = 0.0
        peak = 0.0
    else:
        r_floor = min(0.187 * diameter_km**0.249, 0.7)      # Pike (1977) floor diameter
        peak = 0.2 * depth_km if diameter_km < 175.0 else 0.0
    wall = np.clip((r - r_floor) / (1.0 - r_floor), 0.0, 1.0)
    inside = floor + depth_km * wall**2
    if peak > 0:
        inside = inside + peak * np.exp(-0.5 * (r / 0.12) ** 2)
    rr = np.maximum(r, 1.0)
    taper = np.clip((EJECTA_END - rr) / (EJECTA_END - 1.5), 0.0, 1.0)
    taper = taper * taper * (3.0 - 2.0 * taper)
    outside = rim * rr**-3.0 * taper
    return np.where(r < 1.0, inside, outside)


def smoothed_profile(r_norm, *, diameter_km: float, depth_km: float, sigma_km: float,
                     rim_km: float | None = None, n: int = 400):
    """The crater profile convolved with a 2-D Gaussian of ``sigma_km`` (radially).

    Used to add only the part of a large crater that a coarse DEM (which already holds the
    crater, blurred) lacks: ``crater_profile - smoothed_profile``.

    Parameters
    ----------
    r_norm : array_like
        Radii where the smoothed profile is wanted, crater radii.
    diameter_km, depth_km, rim_km : float
        As for :func:`crater_profile`.
    sigma_km : float
        Gaussian standard deviation, km (about the DEM's cell size / 2).
    n : int, optional
        Radial samples of the quadrature.

    Returns
    -------
    ndarray
        Smoothed height change, km.
    """
    radius = 0.5 * diameter_km
    s = sigma_km / radius
    r_max = EJECTA_END + 4.0 * s
    rp = (np.arange(n) + 0.5) * (r_max / n)
    dr = r_max / n
    prof = crater_profile(rp, diameter_km=diameter_km, depth_km=depth_km, rim_km=rim_km)
    r_out = np.linspace(0.0, r_max, n)
    # Azimuthal average of the 2-D Gaussian: exp(-(r-r')^2/2s^2) I0e(r r'/s^2) / s^2.
    rr, qq = np.meshgrid(r_out, rp, indexing="ij")
    kern = np.exp(-0.5 * ((rr - qq) / s) ** 2) * i0e(rr * qq / s**2) / s**2
    table = kern @ (prof * rp * dr)
    return np.interp(np.abs(np.asarray(r_norm, dtype=float)), r_out, table, right=0.0)


R_TABLE = np.linspace(0.0, EJECTA_END, 1024)


@lru_cache(maxsize=512)
def _unit_table(diameter_key: float, softening: float, blur_ratio: float) -> np.ndarray:
    # Profile of unit depth (morphology from diameter_key), softened, minus a blur given as
    # sigma / crater radius (0: no subtraction), sampled at R_TABLE.
    d = diameter_key
    if softening > 0:
        tab = smoothed_profile(R_TABLE, diameter_km=d, depth_km=1.0, sigma_km=softening * d)
    else:
        tab = crater_profile(R_TABLE, diameter_km=d, depth_km=1.0)
    if blur_ratio > 0:
        sigma = np.hypot(blur_ratio * 0.5 * d, softening * d)
        tab = tab - smoothed_profile(R_TABLE, diameter_km=d, depth_km=1.0, sigma_km=sigma)
    tab.setflags(write=False)
    return tab


def profile_table(diameter_km: float, depth_km: float, *, softening: float = 0.0,
                  blur_sigma_km: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A crater's radial profile as a lookup table (cached by morphology).

    Parameters
    ----------
    diameter_km, depth_km : float
    softening : float, optional
        Degradation: the profile blurred by a Gaussian of ``softening * D`` (rounds the rim
        crest and the bowl edge as erosion does).
    blur_sigma_km : float, optional
        When > 0, subtract the profile as a DEM of that Gaussian blur already holds it.

    Returns
    -------
    r_norm : ndarray, shape (1024,)
        Radii 0..EJECTA_END, crater radii.
    height_km : ndarray, shape (1024,)
    """
    d = float(diameter_km)
    # Simple craters share one shape; complex ones change slowly with D (floor, peak): the
    # shape is cached on a 3 % ladder of D and 2 significant digits of the blur.
    key = 1.0 if d < SIMPLE_COMPLEX_KM else float(1.03 ** round(np.log(d) / np.log(1.03)))
    ratio = float(f"{blur_sigma_km / (0.5 * d):.2g}") if blur_sigma_km > 0 else 0.0
    return R_TABLE, _unit_table(key, round(float(softening), 4), ratio) * float(depth_km)


def sample_sfd(area_km2: float, *, d_min_km: float, d_max_km: float, n1_per_km2: float = 0.01,
               slope: float = -2.0, rng: np.random.Generator):
    """Draw crater diameters from a cumulative power-law size-frequency distribution.

    ``N(>D) = n1 * D^slope`` per km^2 (D in km); ``n1 = 0.01`` is about the density of
    3.5 Ga maria (Neukum 2001), highlands are near saturation (0.05-0.1).

    Parameters
    ----------
    area_km2 : float
        Surface area, km^2.
    d_min_km, d_max_km : float
        Diameter range, km.
    n1_per_km2 : float, optional
        Cumulative density of craters larger than 1 km, per km^2.
    slope : float, optional
        Cumulative slope (negative).
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (N,)
        Diameters, km (N Poisson-distributed).
    """
    if not (0 < d_min_km < d_max_km) or slope >= 0:
        raise ValueError("need 0 < d_min_km < d_max_km and a negative slope")
    expected = area_km2 * n1_per_km2 * (d_min_km**slope - d_max_km**slope)
    count = rng.poisson(max(expected, 0.0))
    u = rng.random(count)
    lo, hi = d_min_km**slope, d_max_km**slope
    return (lo + u * (hi - lo)) ** (1.0 / slope)
