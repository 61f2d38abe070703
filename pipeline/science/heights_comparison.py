"""The seed's HeightsComparison (section 6, eq. 10-12) for points of the surface.

The height of a point from the catalogue objects around it (a sphere or an ME-axis-aligned cube
of radius r in units of R), by inverse-distance weights ``D^-p / sum D^-p`` with the power p
chosen by leave-one-out RMS, compared with the DEM height there: :func:`heights_comparison`
for one point, :func:`compare_points` for many, :func:`octant_table` for the seed's Table 2
columns per octant.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from pipeline.core.config import R_MOON_KM
from pipeline.core.errors import InputError

__all__ = ["MAX_REF", "SelectionTooLarge", "heights_comparison", "compare_points",
           "octant_table"]

#: Most reference objects of one selection: the leave-one-out holds every pair (N^2 x 3
#: floats; 3,410 objects, radius 0.8 R at 0, 0: 1.0 GB peak and 11 s, measured).
MAX_REF = 4000


class SelectionTooLarge(ValueError):
    """More reference objects around a point than :func:`heights_comparison` takes."""


def heights_comparison(lat_deg: float, lon_deg: float, cat, dem, *, radius_r: float = 0.05,
                       shape: str = "sphere", power="auto", p_grid=None, min_ref: int = 3,
                       exclude=(), max_ref: int = MAX_REF, radius_km: float = R_MOON_KM):
    """The seed's HeightsComparison for one point.

    Parameters
    ----------
    lat_deg, lon_deg : float
        The point, degrees.
    cat : pipeline.catalogue.catalogue.Catalogue
        Reference objects (``h_km``).
    dem : pipeline.geometry.dem.Dem
        The DEM giving H.
    radius_r : float
        Selection radius / half-side in units of R.
    shape : {"sphere", "cube"}
    power : "auto" or float
        IDW power, or choose it by leave-one-out RMS over ``p_grid``.
    p_grid : array_like, optional
        Powers tried (default :data:`pipeline.science.idw.DEFAULT_P_GRID`).
    min_ref : int
        Fewest reference objects.
    exclude : sequence of int
        Catalogue rows left out of the selection (e.g. the crater whose height is sought).
    max_ref : int
        Most reference objects (:data:`MAX_REF`).
    radius_km : float
        The Moon sphere's radius R, km (``body.radius_km``): the unit of ``radius_r`` and the
        sphere the point and the objects' directions are placed on for the distances. The
        catalogue's own positions select the objects.

    Returns
    -------
    dict
        ``P, RMS_km, H_N_km, H_km, delta_km, sigma_km, n_ref, octant`` and ``selection``
        (per object: index, distance_km, weight, h_km, h_loo_km), ``p_curve``.

    Raises
    ------
    InputError
        Fewer than ``min_ref`` reference objects around the point.
    SelectionTooLarge
        More than ``max_ref``.
    """
    from pipeline.geometry.selenography import latlon_to_xyz, octant
    from pipeline.science.idw import DEFAULT_P_GRID, choose_p_loo, idw_height, idw_weights, loo_rms

    point = latlon_to_xyz(lat_deg, lon_deg, radius_km=radius_km)
    idx = cat.select(lat_deg, lon_deg, radius_r * radius_km, shape=shape, unit="km")
    h_all = cat.column("h_km").astype(float)
    idx = idx[np.isfinite(h_all[idx]) & ~np.isin(idx, np.asarray(exclude, dtype=int))]
    if len(idx) < min_ref:
        raise InputError(None, f"only {len(idx)} catalogue objects within {radius_r} R "
                         f"({shape}) of {lat_deg}, {lon_deg}: need {min_ref}; enlarge --radius")
    if len(idx) > max_ref:
        raise SelectionTooLarge(f"{len(idx)} catalogue objects within {radius_r:g} R ({shape}) "
                                f"of {lat_deg}, {lon_deg}, over {max_ref} (the leave-one-out "
                                "holds every pair): reduce the radius")
    ref = latlon_to_xyz(cat.column("lat_deg")[idx].astype(float),
                        cat.column("lon_deg")[idx].astype(float), radius_km=radius_km)
    h = h_all[idx]
    curve = None
    if power == "auto":
        choice = choose_p_loo(ref, h, p_grid=DEFAULT_P_GRID if p_grid is None else p_grid)
        p, rms = choice.p, choice.rms_km
        curve = {"p": choice.p_grid.tolist(), "rms_km": choice.rms_grid_km.tolist()}
    else:
        p = float(power)
        rms = loo_rms(ref, h, p=p)
    est = idw_height(point[None, :], ref, h, p=p)
    h_n = float(est.h_km[0])
    h_dem = float(dem.height_km(lat_deg, lon_deg))
    dist = np.linalg.norm(ref - point, axis=1)
    w = idw_weights(dist, p=p)
    h_loo = idw_height(ref, ref, h, p=p, exclude_self=True).h_km
    return {
        "lat_deg": lat_deg, "lon_deg": lon_deg, "radius_r": radius_r, "shape": shape,
        "octant": int(octant(point)), "n_ref": int(len(idx)),
        "P": p, "RMS_km": rms, "H_N_km": h_n, "H_km": h_dem, "delta_km": h_dem - h_n,
        "sigma_km": float(est.sigma_km[0]), "p_curve": curve,
        "selection": {"index": idx, "distance_km": dist, "weight": w, "h_km": h,
                      "h_loo_km": h_loo},
    }


#: the per-point columns of :func:`compare_points`, and the keys of :func:`heights_comparison`
#: they come from
_POINT_COLUMNS = {"p": "P", "rms_km": "RMS_km", "h_idw_km": "H_N_km", "h_dem_km": "H_km",
                  "delta_km": "delta_km", "sigma_km": "sigma_km", "n_ref": "n_ref"}


def compare_points(lat_deg, lon_deg, cat, dem, *, exclude_rows=None, radius_r: float = 0.05,
                   shape: str = "sphere", power="auto", p_grid=None, min_ref: int = 3,
                   lat_limit_deg: float = 90.0, lon_limit_deg: float = 180.0,
                   radius_km: float = R_MOON_KM,
                   progress: Callable[[Iterable], Iterable] | None = None
                   ) -> dict[str, np.ndarray]:
    """:func:`heights_comparison` at each of N points, keeping those with an estimate.

    A point is left out when it is not finite, lies outside ``|lat| <= lat_limit_deg`` and
    ``|lon| <= lon_limit_deg`` (where the DEM is trusted), has fewer than ``min_ref``
    reference objects around it, or gets no finite DEM height.

    Parameters
    ----------
    lat_deg, lon_deg : array_like, shape (N,)
        The points, planetocentric degrees, east longitude in -180..180.
    cat : pipeline.catalogue.catalogue.Catalogue
    dem : pipeline.geometry.dem.Dem
    exclude_rows : array_like of int, shape (N,), optional
        Per point, a catalogue row left out of its reference objects (the crater whose height
        is sought), or -1 for none. Default: none.
    radius_r, shape, power, p_grid, min_ref, radius_km
        As :func:`heights_comparison`.
    lat_limit_deg, lon_limit_deg : float, optional
        The area where heights are compared, degrees (``dem.lat_limit_deg``/``lon_limit_deg``).
    progress : callable, optional
        Wraps the loop over points (e.g. a progress bar); it must yield what it is given.

    Returns
    -------
    dict of str to ndarray, shape (K,)
        ``index`` (int: the point's position in the input, increasing), ``p``, ``rms_km``,
        ``h_idw_km`` (H_N), ``h_dem_km`` (H), ``delta_km`` (H - H_N), ``sigma_km`` and
        ``n_ref`` (int).

    Raises
    ------
    SelectionTooLarge
        A point has more than :data:`MAX_REF` reference objects around it.
    """
    lat = np.asarray(lat_deg, float).reshape(-1)
    lon = np.asarray(lon_deg, float).reshape(-1)
    excl = np.full(len(lat), -1) if exclude_rows is None else \
        np.asarray(exclude_rows, int).reshape(-1)
    steps = range(len(lat)) if progress is None else progress(range(len(lat)))
    found: list[tuple[int, dict]] = []
    for k in steps:
        if not np.isfinite(lat[k]) or abs(lat[k]) > lat_limit_deg or \
                abs(lon[k]) > lon_limit_deg:
            continue
        try:
            res = heights_comparison(float(lat[k]), float(lon[k]), cat, dem, radius_r=radius_r,
                                     shape=shape, power=power, p_grid=p_grid, min_ref=min_ref,
                                     exclude=[excl[k]] if excl[k] >= 0 else [],
                                     radius_km=radius_km)
        except InputError:  # too few reference objects around this point
            continue
        if np.isfinite(res["H_km"]):
            found.append((k, res))
    out = {"index": np.array([k for k, _ in found], dtype=int)}
    for col, key in _POINT_COLUMNS.items():
        out[col] = np.array([r[key] for _, r in found],
                            dtype=int if col == "n_ref" else float)
    return out


def octant_table(octants, *, p, rms_km, h_idw_km, h_dem_km, delta_km) -> list[dict]:
    """The seed's Table 2 columns per octant from per-point values.

    Parameters
    ----------
    octants : array_like of int, shape (N,)
        Each point's octant, 1..8 (:func:`pipeline.geometry.selenography.octant`).
    p, rms_km, h_idw_km, h_dem_km, delta_km : array_like, shape (N,)
        Each point's IDW power, leave-one-out RMS (km), IDW height H_N, DEM height H and
        ``H - H_N`` (km).

    Returns
    -------
    list of dict
        One per octant present, in increasing order: ``octant``, ``n_points``, ``P`` (the
        median power), ``RMS_km`` (the median leave-one-out RMS), ``H_N_km`` and ``H_km`` (the
        mean IDW and DEM heights), ``delta_km`` (the mean of ``H - H_N``) and ``sigma_km``
        (its sample standard deviation; 0 for one point).
    """
    octants = np.asarray(octants, int).reshape(-1)
    cols = [np.asarray(c, float).reshape(-1) for c in (p, rms_km, h_idw_km, h_dem_km, delta_km)]
    p, rms_km, h_idw_km, h_dem_km, delta_km = cols
    out = []
    for o in sorted(set(octants.tolist())):
        sel = octants == o
        delta = delta_km[sel]
        out.append({
            "octant": o, "n_points": int(sel.sum()),
            "P": float(np.median(p[sel])),
            "RMS_km": float(np.median(rms_km[sel])),
            "H_N_km": float(np.mean(h_idw_km[sel])),
            "H_km": float(np.mean(h_dem_km[sel])),
            "delta_km": float(np.mean(delta)),
            "sigma_km": float(np.std(delta, ddof=1)) if len(delta) > 1 else 0.0,
        })
    return out
