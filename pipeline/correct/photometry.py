"""Lunar photometric functions: Lommel-Seeliger, lunar-Lambert (McEwen) and Hapke (ISIS form).

All functions are vectorised over numpy arrays of any (broadcastable) shape and take the
cosines of the incidence and emission angles and the phase angle in degrees, the way the
renderer (:mod:`pipeline.simulate.render`) and the photometric normalisation of the ``correct``
stage use them. :func:`photometric_angles` computes the three angles from surface normals and the
directions to the Sun and the camera.

The values returned are reflectances ``I/F`` for a unit albedo parameter (lunar-Lambert,
Lommel-Seeliger) or the bidirectional reflectance factor of the Hapke model (ISIS
``HapkeLROC``); normalise a measured image to a reference geometry with
:func:`normalization_factor`.

References
----------
McEwen, A. S. (1991), Photometric functions for photoclinometry and other applications,
Icarus 92, 298-311.
McEwen, A. S. (1996), A precise lunar photometric function, LPSC XXVII, 841.
Hapke, B. (2012), Theory of Reflectance and Emittance Spectroscopy, 2nd ed., CUP.
Sato, H. et al. (2014), Resolved Hapke parameter maps of the Moon, JGR Planets 119, 1775-1805.
USGS ISIS3 ``HapkeLROC`` photometric model (``lrowacphomap``), public domain.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from pipeline.core.config import resource_path
from pipeline.core.errors import InputError

#: McEwen (1996) cubic for the lunar-Lambert limb-darkening parameter L(phase), phase in deg.
MCEWEN_L_COEFFS = (1.0, -0.019, 0.242e-3, -1.46e-6)

HAPKE_TABLE = resource_path("data/photometry/hapke_wac.json")


@dataclass(frozen=True)
class HapkeParams:
    """Parameters of the ISIS ``HapkeLROC`` model (names as in the WAC parameter cube).

    Attributes
    ----------
    w : float
        Single-scattering albedo.
    b, c : float
        Double Henyey-Greenstein asymmetry and partition (ISIS ``B``, ``C``).
    bc0, hc : float
        Coherent-backscatter opposition amplitude and width.
    bs0, hs : float
        Shadow-hiding opposition amplitude and width.
    theta_deg : float
        Mean macroscopic slope angle, degrees.
    phi : float
        Filling factor (0 disables the porosity factor K).
    """

    w: float = 0.3952
    b: float = 0.2285
    c: float = 0.4203
    bc0: float = 0.0
    hc: float = 1.0
    bs0: float = 1.670
    hs: float = 0.0485
    theta_deg: float = 23.66
    phi: float = 0.0


def _arrays(**named):
    out = []
    for name, value in named.items():
        arr = np.asarray(value, dtype=float)
        if not np.issubdtype(arr.dtype, np.floating):
            raise ValueError(f"{name} must be numeric")
        out.append(arr)
    try:
        return np.broadcast_arrays(*out)
    except ValueError:
        shapes = ", ".join(f"{n}{np.shape(v)}" for n, v in named.items())
        raise ValueError(f"shapes do not broadcast: {shapes}") from None


def photometric_angles(normals, to_sun, to_camera):
    """Cosines of incidence and emission and the phase angle.

    Parameters
    ----------
    normals : array_like, shape (..., 3)
        Surface normals (need not be unit length).
    to_sun : array_like, shape (..., 3) or (3,)
        Directions from the surface towards the Sun.
    to_camera : array_like, shape (..., 3) or (3,)
        Directions from the surface towards the camera.

    Returns
    -------
    cos_i, cos_e : ndarray, shape (...)
        Cosines of the incidence and emission angles (negative when the Sun or the camera
        is below the local horizon).
    phase_deg : ndarray, shape (...)
        Phase angle (Sun - surface - camera), degrees, in [0, 180].
    """
    n, s, c = (np.asarray(a, dtype=float) for a in (normals, to_sun, to_camera))
    for name, a in (("normals", n), ("to_sun", s), ("to_camera", c)):
        if a.shape[-1:] != (3,):
            raise ValueError(f"{name} must have shape (..., 3), got {a.shape}")

    def unit(a):
        norm = np.sqrt(np.einsum("...i,...i->...", a, a))[..., None]
        return a / np.where(norm > 0, norm, 1.0)

    n, s, c = unit(n), unit(s), unit(c)
    n, s, c = np.broadcast_arrays(n, s, c)
    cos_i = np.einsum("...i,...i->...", n, s)
    cos_e = np.einsum("...i,...i->...", n, c)
    phase_deg = np.degrees(np.arccos(np.clip(np.einsum("...i,...i->...", s, c), -1.0, 1.0)))
    return cos_i, cos_e, phase_deg


def mcewen_L(phase_deg):
    """Lunar-Lambert partition L(phase) of McEwen (1996).

    Parameters
    ----------
    phase_deg : array_like
        Phase angle, degrees (the cubic reaches 0 near 105 deg and is clipped there).

    Returns
    -------
    L : ndarray
        Weight of the Lommel-Seeliger term, 1 at opposition, clipped to [0, 1].
    """
    g = np.asarray(phase_deg, dtype=float)
    a0, a1, a2, a3 = MCEWEN_L_COEFFS
    return np.clip(a0 + g * (a1 + g * (a2 + g * a3)), 0.0, 1.0)


def lommel_seeliger(cos_i, cos_e):
    """Lommel-Seeliger reflectance ``2 cos i / (cos i + cos e)`` (unit albedo).

    Parameters
    ----------
    cos_i, cos_e : array_like
        Cosines of incidence and emission (broadcastable).

    Returns
    -------
    ndarray
        Reflectance, 0 where the Sun or the camera is below the horizon.
    """
    mu0, mu = _arrays(cos_i=cos_i, cos_e=cos_e)
    ok = (mu0 > 0) & (mu > 0)
    denom = np.where(ok, mu0 + mu, 1.0)
    return np.where(ok, 2.0 * mu0 / denom, 0.0)


def lunar_lambert(cos_i, cos_e, phase_deg, *, L=None):
    """Lunar-Lambert reflectance ``(1 - L) cos i + 2 L cos i / (cos i + cos e)`` (unit albedo).

    Parameters
    ----------
    cos_i, cos_e : array_like
        Cosines of incidence and emission.
    phase_deg : array_like
        Phase angle, degrees; used for ``L`` when ``L`` is None.
    L : float or array_like, optional
        Limb-darkening partition; default :func:`mcewen_L` of the phase.

    Returns
    -------
    ndarray
        Reflectance (broadcast shape), 0 where the Sun or the camera is below the horizon.
    """
    mu0, mu, g = _arrays(cos_i=cos_i, cos_e=cos_e, phase_deg=phase_deg)
    weight = mcewen_L(g) if L is None else np.broadcast_to(np.asarray(L, dtype=float), mu0.shape)
    ok = (mu0 > 0) & (mu > 0)
    denom = np.where(ok, mu0 + mu, 1.0)
    value = (1.0 - weight) * mu0 + 2.0 * weight * mu0 / denom
    return np.where(ok, value, 0.0)


def _h_function(x, w):
    # Hapke's (2002) approximation of Chandrasekhar's H, as in ISIS HGfunc.
    r0 = (1.0 - np.sqrt(1.0 - w)) / (1.0 + np.sqrt(1.0 - w))
    x = np.abs(x)
    safe = np.where(x > 0, x, 1.0)
    hx = 1.0 - w * safe * (r0 + (1.0 - 2.0 * r0 * safe) * 0.5 * np.log((1.0 + safe) / safe))
    return np.where(x > 0, 1.0 / hx, 1.0)


def hapke(cos_i, cos_e, phase_deg, params: HapkeParams | None = None):
    """Hapke bidirectional reflectance, the ISIS ``HapkeLROC`` form (Sato et al. 2014).

    ``r = K w/4 mu0e/(mu0e + mue) [p(g)(1 + Bs0 Bs(g)) + M(mu0e, mue)] [1 + Bc0 Bc(g)] S``,
    with the double Henyey-Greenstein ``p(g)``, shadow-hiding and coherent-backscatter
    opposition terms, the multiple-scattering term from Hapke's H-function approximation and
    the macroscopic roughness correction ``S`` (Hapke 1984) for the slope ``theta``.

    Parameters
    ----------
    cos_i, cos_e : array_like
        Cosines of incidence and emission (broadcastable).
    phase_deg : array_like
        Phase angle, degrees.
    params : HapkeParams, optional
        Model parameters; default the WAC 604 nm medians (:func:`wac_hapke_params`).

    Returns
    -------
    ndarray
        Reflectance factor, 0 where the Sun or the camera is below the horizon.
    """
    p = params if params is not None else HapkeParams()
    mu0, mu, g_deg = _arrays(cos_i=cos_i, cos_e=cos_e, phase_deg=phase_deg)
    ok = (mu0 > 0) & (mu > 0)
    mu0 = np.clip(mu0, 1e-6, 1.0)
    mu = np.clip(mu, 1e-6, 1.0)
    g = np.radians(np.clip(g_deg, 0.0, 179.999))
    w, b, c = p.w, p.b, p.c

    k = 1.0
    if p.phi != 0.0:
        ck = 1.209 * p.phi ** (2.0 / 3.0)
        k = -np.log(1.0 - ck) / ck

    cosg = np.cos(g)
    b2 = b * b
    pg = (0.5 * (1.0 + c) * (1.0 - b2) / (1.0 - 2.0 * b * cosg + b2) ** 1.5
          + 0.5 * (1.0 - c) * (1.0 - b2) / (1.0 + 2.0 * b * cosg + b2) ** 1.5)
    tang2 = np.tan(0.5 * g)
    bsg = 1.0 / (1.0 + tang2 / p.hs) if p.hs != 0.0 else np.zeros_like(g)
    if p.hc != 0.0:
        x = tang2 / p.hc
        xs = np.where(x > 0, x, 1.0)
        bcg = np.where(x > 0, (1.0 + (1.0 - np.exp(-xs)) / xs) / (2.0 * (1.0 + xs) ** 2), 1.0)
    else:
        bcg = np.zeros_like(g)

    theta = np.radians(p.theta_deg)
    if theta <= 0.0:
        mie = _h_function(mu0 / k, w) * _h_function(mu / k, w) - 1.0
        r = k * w / 4.0 * mu0 / (mu0 + mu) * (pg * (1.0 + p.bs0 * bsg) + mie) * (1.0 + p.bc0 * bcg)
        return np.where(ok, r, 0.0)

    tan_t = np.tan(theta)
    cot_t = 1.0 / tan_t
    chi = 1.0 / np.sqrt(1.0 + np.pi * tan_t**2)
    sini = np.sqrt(1.0 - mu0**2)
    sine = np.sqrt(1.0 - mu**2)
    coti = mu0 / np.maximum(sini, 1e-10)
    cote = mu / np.maximum(sine, 1e-10)
    e1i = np.exp(np.minimum(-2.0 / np.pi * cot_t * coti, 23.0))
    e2i = np.exp(np.minimum(-1.0 / np.pi * cot_t**2 * coti**2, 23.0))
    e1e = np.exp(np.minimum(-2.0 / np.pi * cot_t * cote, 23.0))
    e2e = np.exp(np.minimum(-1.0 / np.pi * cot_t**2 * cote**2, 23.0))
    eta_i = chi * (mu0 + sini * tan_t * e2i / (2.0 - e1i))
    eta_e = chi * (mu + sine * tan_t * e2e / (2.0 - e1e))

    sinei = sine * sini
    cospsi = np.where(sinei > 0, (cosg - mu * mu0) / np.where(sinei > 0, sinei, 1.0), 1.0)
    psi = np.arccos(np.clip(cospsi, -1.0, 1.0))
    cospsi = np.cos(psi)
    half = 0.5 * psi
    fpsi = np.where(half < 0.5 * np.pi - 1e-9,
                    np.exp(np.minimum(-2.0 * np.tan(np.minimum(half, 1.5707)), 23.0)), 0.0)
    sin2 = np.sin(half) ** 2
    pp = psi / np.pi

    i_le_e = mu0 >= mu          # incidence <= emission
    den_a = 2.0 - e1e - pp * e1i
    den_b = 2.0 - e1i - pp * e1e
    mu0e = np.where(i_le_e, chi * (mu0 + sini * tan_t * (cospsi * e2e + sin2 * e2i) / den_a),
                    chi * (mu0 + sini * tan_t * (e2i - sin2 * e2e) / den_b))
    mue = np.where(i_le_e, chi * (mu + sine * tan_t * (e2e - sin2 * e2i) / den_a),
                   chi * (mu + sine * tan_t * (cospsi * e2i + sin2 * e2e) / den_b))
    mie = _h_function(mu0e / k, w) * _h_function(mue / k, w) - 1.0
    q = np.where(i_le_e, mu0 / eta_i, mu / eta_e)
    s = mue * mu0 * chi / (eta_e * eta_i * (1.0 - fpsi + fpsi * chi * q))
    r = (k * w / 4.0 * mu0e / (mu0e + mue) * (pg * (1.0 + p.bs0 * bsg) + mie)
         * (1.0 + p.bc0 * bcg) * s)
    return np.where(ok, r, 0.0)


def wac_hapke_params(*, band_nm: int = 604, path: str | Path | None = None) -> HapkeParams:
    """Median HapkeLROC parameters of one LROC WAC band (Sato et al. 2014 maps).

    Parameters
    ----------
    band_nm : int, optional
        WAC band centre, nm: 321, 360, 415, 566, 604, 643 or 689.
    path : str or Path, optional
        The JSON table (default ``data/photometry/hapke_wac.json``, derived by
        ``scripts/derive_hapke_params.py`` from the ISIS WAC parameter cube).

    Returns
    -------
    HapkeParams
    """
    path = Path(path) if path is not None else HAPKE_TABLE
    try:
        table = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(path, f"unreadable Hapke table ({exc})") from None
    key = str(int(band_nm))
    if key not in table.get("bands", {}):
        raise InputError(path, f"no WAC band {band_nm} nm (have {sorted(table['bands'])})")
    entry = table["bands"][key]
    fields = set(asdict(HapkeParams()))
    return HapkeParams(**{k: float(v) for k, v in entry.items() if k in fields})


def reflectance(model: str, cos_i, cos_e, phase_deg, *, hapke_params: HapkeParams | None = None):
    """Dispatch to a photometric function by name.

    Parameters
    ----------
    model : {"lunar_lambert", "lommel_seeliger", "hapke", "lambert"}
    cos_i, cos_e, phase_deg : array_like
        Angles as for :func:`lunar_lambert`.
    hapke_params : HapkeParams, optional

    Returns
    -------
    ndarray
    """
    if model == "lunar_lambert":
        return lunar_lambert(cos_i, cos_e, phase_deg)
    if model == "lommel_seeliger":
        return lommel_seeliger(cos_i, cos_e)
    if model == "hapke":
        return hapke(cos_i, cos_e, phase_deg, hapke_params)
    if model == "lambert":
        mu0, mu, _ = _arrays(cos_i=cos_i, cos_e=cos_e, phase_deg=phase_deg)
        return np.where((mu0 > 0) & (mu > 0), mu0, 0.0)
    raise ValueError(f"unknown photometric model {model!r}")


def normalization_factor(cos_i, cos_e, phase_deg, *, model: str = "lunar_lambert",
                         ref_incidence_deg: float = 30.0, ref_emission_deg: float = 0.0,
                         ref_phase_deg: float = 30.0,
                         hapke_params: HapkeParams | None = None):
    """Factor that takes a measured I/F to the reference geometry: ``r(ref) / r(i, e, g)``.

    Parameters
    ----------
    cos_i, cos_e, phase_deg : array_like
        The observed geometry.
    model : str, optional
        See :func:`reflectance`.
    ref_incidence_deg, ref_emission_deg, ref_phase_deg : float, optional
        Reference geometry (ISIS uses 30/0/30 for lunar-Lambert, 60/0/60 for HapkeLROC).
    hapke_params : HapkeParams, optional

    Returns
    -------
    ndarray
        The factor; NaN where the observed reflectance is 0 (shadow, behind the limb).
    """
    ref = reflectance(model, np.cos(np.radians(ref_incidence_deg)),
                      np.cos(np.radians(ref_emission_deg)), ref_phase_deg,
                      hapke_params=hapke_params)
    obs = reflectance(model, cos_i, cos_e, phase_deg, hapke_params=hapke_params)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(obs > 0, ref / np.where(obs > 0, obs, 1.0), np.nan)
