"""Selenographic coordinates: the Moon sphere, the ME/PA frames and the seed paper's units.

Everything here is vectorised and broadcasts like numpy. Conventions (see
``docs/selenography.md`` and the project's CONVENTIONS):

* The Moon is a sphere of radius :data:`R_MOON_KM` (IAU 2015 / LOLA), the default of
  ``body.radius_km`` (:mod:`pipeline.core.config` owns the number).
* Internal frame: Moon-fixed mean-Earth/polar-axis (``MOON_ME``), kilometres; +x towards
  0N 0E, +y towards 0N 90E, +z towards the north pole.
* Latitude/longitude are planetocentric degrees, longitude east-positive; longitudes are
  accepted in any range (0..360 included) and returned in [-180, 180).
* Heights are km above the reference sphere (:data:`R_MOON_KM`).
* The seed paper (Andreev & Nefedyev 2020, eq. 1) writes rectangular selenographic
  coordinates ``xi = R sin(lon) cos(lat)`` (= +y), ``eta = R sin(lat)`` (= +z),
  ``zeta = R cos(lon) cos(lat)`` (= +x) in units of an older mean radius
  :data:`SEED_UNIT_RADIUS_KM` = 1738.1 km: :func:`xyz_to_seed` divides the ME vector, component
  by component, by that unit.
"""

from __future__ import annotations

import numpy as np

from pipeline.core.config import R_MOON_KM

__all__ = [
    "R_MOON_KM",
    "SEED_UNIT_RADIUS_KM",
    "PA_TO_ME_ANGLES_ARCSEC",
    "wrap_lon_deg",
    "latlon_to_xyz",
    "xyz_to_latlon",
    "xyz_to_seed",
    "seed_to_xyz",
    "octant",
    "great_circle_km",
    "chord_km",
    "me_from_pa_rotation",
    "pa_to_me",
    "me_to_pa",
]

#: The seed paper's unit of length for xi, eta, zeta, km (an older lunar mean radius).
SEED_UNIT_RADIUS_KM = 1738.1

#: NAIF TK frame angles (arcsec) of MOON_ME relative to MOON_PA, axes (3, 2, 1), per ephemeris.
#: DE421: ``moon_080317.tf`` frame 31007 (MOON_ME_DE421 relative to MOON_PA_DE421).
#: DE403: ``moon_060721.tf`` frame 31003 (MOON_ME_DE403 relative to MOON_PA_DE403); this is
#: the constant rotation stored in the BodyRotation table of the ISIS Apollo 15 cubes.
#: DE440: ``moon_de440_220930.tf`` frame 31009 (MOON_ME_DE440_ME421 relative to MOON_PA_DE440).
PA_TO_ME_ANGLES_ARCSEC = {
    "DE421": (67.92, 78.56, 0.30),
    "DE403": (63.8986, 79.0768, 0.1462),
    "DE440": (67.8526, 78.6944, 0.2785),
}

_ARCSEC_RAD = np.pi / (180.0 * 3600.0)


def _vectors(xyz, name: str) -> np.ndarray:
    """Return ``xyz`` as a float array of shape (..., 3) or raise ValueError."""
    arr = np.asarray(xyz, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {arr.shape}")
    return arr


def wrap_lon_deg(lon):
    """Wrap longitudes into [-180, 180).

    Parameters
    ----------
    lon : array_like
        Longitudes in degrees, any range (e.g. 0..360 east), any shape.

    Returns
    -------
    ndarray
        Same shape, degrees east in [-180, 180). NaN stays NaN.

    Examples
    --------
    >>> wrap_lon_deg([0.0, 190.0, 360.0, -190.0, 180.0]).tolist()
    [0.0, -170.0, 0.0, 170.0, -180.0]
    """
    lon = np.asarray(lon, dtype=float)
    out = np.mod(lon + 180.0, 360.0) - 180.0
    # np.mod can return 360 - tiny for tiny negative inputs: keep the half-open interval.
    return np.where(out >= 180.0, out - 360.0, out)


def latlon_to_xyz(lat_deg, lon_deg, h_km=0.0, *, radius_km: float = R_MOON_KM) -> np.ndarray:
    """Planetocentric latitude, longitude and height to Moon-fixed Cartesian coordinates.

    Parameters
    ----------
    lat_deg : array_like
        Planetocentric latitude, degrees in [-90, 90].
    lon_deg : array_like
        East longitude, degrees (any range).
    h_km : array_like, optional
        Height above the sphere of radius ``radius_km``, km. Default 0.
    radius_km : float, optional
        Radius of the reference sphere, km. Default :data:`R_MOON_KM`.

    Returns
    -------
    ndarray, shape (..., 3)
        x, y, z in km in the frame the longitudes refer to (MOON_ME for selenographic ones);
        ``...`` is the broadcast shape of the three inputs.

    Raises
    ------
    ValueError
        If a latitude lies outside [-90, 90] or the inputs do not broadcast.
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    h = np.asarray(h_km, dtype=float)
    if np.any(np.abs(lat) > 90.0):
        raise ValueError("lat_deg must lie in [-90, 90]")
    lat, lon, h = np.broadcast_arrays(lat, lon, h)
    phi = np.radians(lat)
    lam = np.radians(lon)
    r = radius_km + h
    cphi = np.cos(phi)
    return np.stack([r * cphi * np.cos(lam), r * cphi * np.sin(lam), r * np.sin(phi)], axis=-1)


def xyz_to_latlon(xyz, *, radius_km: float = R_MOON_KM):
    """Moon-fixed Cartesian coordinates to planetocentric latitude, longitude and height.

    Parameters
    ----------
    xyz : array_like, shape (..., 3)
        Cartesian coordinates, km.
    radius_km : float, optional
        Radius of the reference sphere the height refers to, km. Default :data:`R_MOON_KM`.

    Returns
    -------
    lat_deg : ndarray, shape (...)
        Planetocentric latitude, degrees.
    lon_deg : ndarray, shape (...)
        East longitude in [-180, 180), degrees (0 on the polar axis).
    h_km : ndarray, shape (...)
        Distance from the centre minus ``radius_km``, km.
    """
    v = _vectors(xyz, "xyz")
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    rho = np.hypot(x, y)
    lat = np.degrees(np.arctan2(z, rho))
    lon = wrap_lon_deg(np.degrees(np.arctan2(y, x)))
    h = np.sqrt(rho * rho + z * z) - radius_km
    return lat, lon, h


def xyz_to_seed(xyz, *, unit_radius_km: float = SEED_UNIT_RADIUS_KM) -> np.ndarray:
    """ME Cartesian coordinates to the seed paper's (xi, eta, zeta).

    ``xi = y / unit``, ``eta = z / unit``, ``zeta = x / unit``: for a point at radius r this
    is eq. 1 of the seed, ``xi = (r/unit) sin(lon) cos(lat)``, ``eta = (r/unit) sin(lat)``,
    ``zeta = (r/unit) cos(lon) cos(lat)``.

    Parameters
    ----------
    xyz : array_like, shape (..., 3)
        MOON_ME coordinates, km.
    unit_radius_km : float, optional
        Unit of length, km. Default :data:`SEED_UNIT_RADIUS_KM` (1738.1 km, the seed's);
        configurable as ``body.seed_unit_radius_km``.

    Returns
    -------
    ndarray, shape (..., 3)
        (xi, eta, zeta), dimensionless (in units of ``unit_radius_km``).

    Examples
    --------
    >>> xyz_to_seed(latlon_to_xyz(0.0, 90.0), unit_radius_km=R_MOON_KM).round(12).tolist()
    [1.0, 0.0, 0.0]
    """
    v = _vectors(xyz, "xyz")
    if not unit_radius_km > 0:
        raise ValueError("unit_radius_km must be positive")
    return v[..., [1, 2, 0]] / unit_radius_km


def seed_to_xyz(xez, *, unit_radius_km: float = SEED_UNIT_RADIUS_KM) -> np.ndarray:
    """The seed paper's (xi, eta, zeta) to ME Cartesian coordinates; inverse of xyz_to_seed.

    Parameters
    ----------
    xez : array_like, shape (..., 3)
        (xi, eta, zeta) in units of ``unit_radius_km``.
    unit_radius_km : float, optional
        Unit of length, km. Default :data:`SEED_UNIT_RADIUS_KM`.

    Returns
    -------
    ndarray, shape (..., 3)
        MOON_ME x, y, z, km.
    """
    v = _vectors(xez, "xez")
    if not unit_radius_km > 0:
        raise ValueError("unit_radius_km must be positive")
    return v[..., [2, 0, 1]] * unit_radius_km


def octant(xyz) -> np.ndarray:
    """Octant number 1..8 of ME points (seed section 4, numbering fixed by the project).

    Standard Cartesian octants in ME (x, y, z) = (zeta, xi, eta)::

        1: (+,+,+)  2: (-,+,+)  3: (-,-,+)  4: (+,-,+)
        5: (+,+,-)  6: (-,+,-)  7: (-,-,-)  8: (+,-,-)

    i.e. 1..4 north, counter-clockwise in longitude from 0E (1: 0..90E, 2: 90..180E,
    3: -180..-90, 4: -90..0), 5..8 the same in the south. Octant 1 is on the near side,
    octant 3 on the far side. A zero coordinate counts as positive.

    Parameters
    ----------
    xyz : array_like, shape (..., 3)
        MOON_ME coordinates (any unit; seed (xi, eta, zeta) must be converted first).

    Returns
    -------
    ndarray of int, shape (...)
        1..8; 0 where a coordinate is not finite.
    """
    v = _vectors(xyz, "xyz")
    xneg = v[..., 0] < 0
    yneg = v[..., 1] < 0
    zneg = v[..., 2] < 0
    # quadrant in the xy-plane counted counter-clockwise from +x: (+,+)1 (-,+)2 (-,-)3 (+,-)4
    quad = np.where(yneg, np.where(xneg, 3, 4), np.where(xneg, 2, 1))
    out = quad + 4 * zneg.astype(int)
    return np.where(np.all(np.isfinite(v), axis=-1), out, 0).astype(int)


def great_circle_km(lat1, lon1, lat2, lon2, *, radius_km: float = R_MOON_KM) -> np.ndarray:
    """Great-circle distance on a sphere (numerically stable at all separations).

    Parameters
    ----------
    lat1, lon1, lat2, lon2 : array_like
        Planetocentric latitudes and east longitudes of the two points, degrees; broadcast.
    radius_km : float, optional
        Sphere radius, km. Default :data:`R_MOON_KM`.

    Returns
    -------
    ndarray, shape (...)
        Distance along the sphere, km (``radius_km`` times the central angle).
    """
    a = latlon_to_xyz(lat1, lon1, radius_km=1.0)
    b = latlon_to_xyz(lat2, lon2, radius_km=1.0)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return radius_km * np.arctan2(cross, dot)


def chord_km(xyz1, xyz2) -> np.ndarray:
    """Straight-line distance between points.

    Parameters
    ----------
    xyz1, xyz2 : array_like, shape (..., 3)
        Cartesian coordinates, km; broadcast.

    Returns
    -------
    ndarray, shape (...)
        Euclidean distance, km. On a sphere of radius R it is ``2 R sin(d / (2 R))`` for a
        great-circle distance d.
    """
    a = _vectors(xyz1, "xyz1")
    b = _vectors(xyz2, "xyz2")
    return np.linalg.norm(a - b, axis=-1)


def _rot(axis: int, angle_rad: float) -> np.ndarray:
    """SPICE frame rotation ``[angle]_axis`` (rotates the frame, not the vector)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    i, j = [(1, 2), (2, 0), (0, 1)][axis - 1]
    m = np.eye(3)
    m[i, i] = c
    m[j, j] = c
    m[i, j] = s
    m[j, i] = -s
    return m


def me_from_pa_rotation(*, ephemeris: str = "DE421") -> np.ndarray:
    """Constant rotation from the principal-axis (PA) to the mean-Earth (ME) lunar frame.

    NAIF defines MOON_ME as a TK frame relative to MOON_PA with ANGLES (a1, a2, a3) about axes
    (3, 2, 1); the TK matrix ``[a1]_3 [a2]_2 [a3]_1`` takes ME components to PA components
    (SPICE frames.req), so ``M = ([a1]_3 [a2]_2 [a3]_1)^T`` and ``X_me = M @ X_pa``.

    Parameters
    ----------
    ephemeris : {"DE421", "DE403", "DE440"}, optional
        Whose constants (see :data:`PA_TO_ME_ANGLES_ARCSEC`). Default "DE421" (as ISIS
        and NAIF use for LRO-era data). "DE403" reproduces the BodyRotation constant table
        of the ISIS Apollo 15 cubes in the shared data to 5e-15.

    Returns
    -------
    ndarray, shape (3, 3)
        Orthonormal, det +1 (a fresh copy).
    """
    try:
        a1, a2, a3 = (a * _ARCSEC_RAD for a in PA_TO_ME_ANGLES_ARCSEC[ephemeris])
    except KeyError:
        raise ValueError(
            f"unknown ephemeris {ephemeris!r}; known: {sorted(PA_TO_ME_ANGLES_ARCSEC)}"
        ) from None
    tk = _rot(3, a1) @ _rot(2, a2) @ _rot(1, a3)
    return tk.T.copy()


def pa_to_me(xyz_pa, *, ephemeris: str = "DE421") -> np.ndarray:
    """Rotate vectors from MOON_PA to MOON_ME.

    Parameters
    ----------
    xyz_pa : array_like, shape (..., 3)
        Vectors in the PA frame (any unit).
    ephemeris : str, optional
        See :func:`me_from_pa_rotation`.

    Returns
    -------
    ndarray, shape (..., 3)
        The same vectors in the ME frame.
    """
    v = _vectors(xyz_pa, "xyz_pa")
    return v @ me_from_pa_rotation(ephemeris=ephemeris).T


def me_to_pa(xyz_me, *, ephemeris: str = "DE421") -> np.ndarray:
    """Rotate vectors from MOON_ME to MOON_PA (inverse of :func:`pa_to_me`).

    Parameters
    ----------
    xyz_me : array_like, shape (..., 3)
        Vectors in the ME frame (any unit).
    ephemeris : str, optional
        See :func:`me_from_pa_rotation`.

    Returns
    -------
    ndarray, shape (..., 3)
        The same vectors in the PA frame.
    """
    v = _vectors(xyz_me, "xyz_me")
    return v @ me_from_pa_rotation(ephemeris=ephemeris)
