"""The seed's HeightsComparison (section 6, eq. 10-12) for one point of the surface.

The height of a point from the catalogue objects around it (a sphere or an ME-axis-aligned cube
of radius r in units of R), by inverse-distance weights ``D^-p / sum D^-p`` with the power p
chosen by leave-one-out RMS, compared with the DEM height there.
"""

from __future__ import annotations

import numpy as np

from pipeline.core.errors import InputError

#: Most reference objects of one selection: the leave-one-out holds every pair (N^2 x 3
#: floats; 3,410 objects, radius 0.8 R at 0, 0: 1.0 GB peak and 11 s, measured).
MAX_REF = 4000


class SelectionTooLarge(ValueError):
    """More reference objects around a point than :func:`heights_comparison` takes."""


def heights_comparison(lat_deg: float, lon_deg: float, cat, dem, *, radius_r: float = 0.05,
                       shape: str = "sphere", power="auto", p_grid=None, min_ref: int = 3,
                       exclude=(), max_ref: int = MAX_REF):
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

    point = latlon_to_xyz(lat_deg, lon_deg)
    idx = cat.select(lat_deg, lon_deg, radius_r, shape=shape, unit="R")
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
                        cat.column("lon_deg")[idx].astype(float))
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
