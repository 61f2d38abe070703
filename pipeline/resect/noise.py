"""The noise model of crater measurements: detections (px) and catalogue positions (km).

One model for both stages that weigh craters: ``identify`` gates and scores its hypotheses with
it, ``resect`` weights its adjustment with it. The parameters live in :class:`NoiseModel`
(their defaults, measured on real frames, are documented in ``docs/resect.md``); the functions
take arrays and return arrays.

Examples
--------
>>> import numpy as np
>>> model = NoiseModel()
>>> detection_sigmas(np.array([10.0]), model=model).round(4)
array([0.5609])
>>> [s.round(3) for s in catalogue_sigmas(np.array([10.0]), model=model)]
[array([0.304]), array([0.403])]
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class NoiseModel:
    """Parameters of the noise model of detections and catalogue craters.

    Attributes
    ----------
    sigma_px : float
        Floor of a detected centre's noise per image coordinate, px.
    sigma_rel : float
        ... plus this fraction of the detected diameter (in quadrature).
    sigma_border_rel, sigma_border_radii : float
        ... times ``1 + sigma_border_rel * max(0, sigma_border_radii - m)^2``, ``m`` the
        centre's distance from the nearest image edge in detected radii (a rim cut by or close
        to the border is fitted on part of its rays).
    cat_sigma_km : float
        Floor of a catalogue centre's horizontal error per axis, km.
    cat_sigma_xy_rel : float
        ... plus this fraction of the crater's diameter (in quadrature): the real catalogues'
        error measured by a three-cornered hat.
    cat_sigma_h_floor_km : float
        Floor of a catalogue centre's height error, km (the terrain under a small crater that
        the DEM smooths).
    cat_sigma_h_rel, cat_sigma_h_max_km : float
        ... plus ``min(cat_sigma_h_rel * D, cat_sigma_h_max_km)`` (in quadrature): the
        floor/rim ambiguity of a catalogue height, saturating with crater depth.
    cat_rim_height_rel, cat_rim_height_max_km : float
        A matched catalogue centre is raised by ``min(cat_rim_height_rel * D,
        cat_rim_height_max_km)`` above its catalogue height: the rim plane the detected
        ellipse belongs to.
    """

    sigma_px: float = 0.55
    sigma_rel: float = 0.011
    sigma_border_rel: float = 0.17
    sigma_border_radii: float = 3.0
    cat_sigma_km: float = 0.05
    cat_sigma_xy_rel: float = 0.03
    cat_sigma_h_floor_km: float = 0.2
    cat_sigma_h_rel: float = 0.035
    cat_sigma_h_max_km: float = 1.1
    cat_rim_height_rel: float = 0.03
    cat_rim_height_max_km: float = 1.5

    @classmethod
    def from_config(cls, section) -> NoiseModel:
        """The model of a config section (an object, e.g. ``ResectConfig``, or its plain
        mapping, e.g. the ``config`` of a stage's manifest): each field that ``section`` has
        by name; the others keep their defaults."""
        get = section.get if isinstance(section, Mapping) else (
            lambda k, d: getattr(section, k, d))
        missing = object()
        values = {f.name: get(f.name, missing) for f in fields(cls)}
        return cls(**{k: v for k, v in values.items() if v is not missing})


_DEFAULT = NoiseModel()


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


def detection_sigmas(diameter_px, *, uv_px=None, width: float = 0.0, height: float = 0.0,
                     model: NoiseModel = _DEFAULT) -> np.ndarray:
    """Centre noise of each detection per image coordinate under ``model``, px.

    Parameters
    ----------
    diameter_px : array_like (N,)
        Detected diameters, px.
    uv_px : array_like (N, 2), optional
        Detected centres, raw image pixels; without them the border term is left out.
    width, height : float
        Image size, px (for the border term).
    model : NoiseModel

    Returns
    -------
    ndarray (N,)
        :func:`sigma_model` with the model's ``sigma_*`` parameters, px.
    """
    return sigma_model(diameter_px, sigma_px=model.sigma_px, sigma_rel=model.sigma_rel,
                       uv_px=uv_px, width=width, height=height,
                       border_rel=model.sigma_border_rel, border_radii=model.sigma_border_radii)


def catalogue_sigmas(diameter_km, *, model: NoiseModel = _DEFAULT
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Position error of each catalogue crater under ``model``.

    Parameters
    ----------
    diameter_km : array_like (N,)
        Catalogue diameters, km.
    model : NoiseModel

    Returns
    -------
    sigma_xy_km : ndarray (N,)
        Horizontal sigma per axis, km: ``hypot(cat_sigma_km, cat_sigma_xy_rel * D)``.
    sigma_h_km : ndarray (N,)
        Height sigma, km: ``hypot(cat_sigma_h_floor_km, min(cat_sigma_h_rel * D,
        cat_sigma_h_max_km))``.
    """
    D_km = np.asarray(diameter_km, float)
    s_xy = np.hypot(model.cat_sigma_km, model.cat_sigma_xy_rel * D_km)
    s_h = np.hypot(model.cat_sigma_h_floor_km,
                   np.minimum(model.cat_sigma_h_rel * D_km, model.cat_sigma_h_max_km))
    return s_xy, s_h


def rim_plane_points(xyz_km, diameter_km, *, model: NoiseModel = _DEFAULT) -> np.ndarray:
    """Catalogue centres raised to the rim plane the detected ellipse belongs to.

    Parameters
    ----------
    xyz_km : array_like (N, 3)
        Catalogue centres, ME, km.
    diameter_km : array_like (N,)
        Their diameters, km.
    model : NoiseModel

    Returns
    -------
    ndarray (N, 3)
        Each centre moved outwards along its radius by ``min(cat_rim_height_rel * D,
        cat_rim_height_max_km)``, ME, km.
    """
    X = np.asarray(xyz_km, float).reshape(-1, 3)
    rim_h = np.minimum(model.cat_rim_height_rel * np.asarray(diameter_km, float),
                       model.cat_rim_height_max_km)
    return X + rim_h[:, None] * X / np.linalg.norm(X, axis=1, keepdims=True)
