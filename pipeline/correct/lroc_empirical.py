"""The LROC empirical photometric function and ISIS ``lronacpho``'s normalisation.

The LROC team's empirical function of the incidence ``i``, emission ``e`` and phase ``g``
(``mu0 = cos i``, ``mu = cos e``), in its two published forms (ISIS ``LROCEmpirical``):

* version 0 / 2014: ``F = exp(A0 + A1 g + A2 mu + A3 mu0)``;
* version 2019: ``F = mu0 / (mu + mu0) exp(B0 + B1 g^2 + B2 g + B3 sqrt(g) + B4 mu + B5 mu0
  + B6 mu0^2)``;

with ``g`` in degrees when the parameter file says ``Units = Degrees`` (radians otherwise).
``lronacpho`` scales each pixel to the reference geometry (``IncRef, EmaRef, PhaRef``,
default 30, 0, 30 deg): ``out = in F(i_ref, e_ref, g_ref) / F(i, e, g)``. Zero incidence or
emission is replaced by 1e-11 deg, as ISIS does.

References
----------
ISIS3 ``lronacpho`` and ``LROCEmpirical`` (USGS Astrogeology, public domain).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LrocEmpiricalParameters", "lroc_empirical", "lronacpho_correction"]


@dataclass(frozen=True)
class LrocEmpiricalParameters:
    """Parameters of one band of the LROC empirical function.

    Parameters
    ----------
    a_terms : tuple of 4 float
        A0..A3 (version 0 / 2014).
    b_terms : tuple of 7 float
        B0..B6 (version 2019).
    algorithm_version : int
        0, 2014 or 2019.
    phase_in_degrees : bool
        ``Units = Degrees`` in the parameter file: the phase enters in degrees.
    incidence_ref_deg, emission_ref_deg, phase_ref_deg : float
        The normalisation's reference geometry.
    band_center_nm : float or None
        ``BandBinCenter`` the parameters are for.
    """

    a_terms: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    b_terms: tuple[float, ...] = (0.0,) * 7
    algorithm_version: int = 0
    phase_in_degrees: bool = False
    incidence_ref_deg: float = 30.0
    emission_ref_deg: float = 0.0
    phase_ref_deg: float = 30.0
    band_center_nm: float | None = None

    def __post_init__(self):
        if self.algorithm_version not in (0, 2014, 2019):
            raise ValueError(f"LROC empirical algorithm version {self.algorithm_version} is "
                             "not 0, 2014 or 2019")
        if len(self.a_terms) != 4 or len(self.b_terms) != 7:
            raise ValueError("the LROC empirical function has 4 A terms and 7 B terms")

    @classmethod
    def from_pvl(cls, doc) -> LrocEmpiricalParameters:
        """The parameters of an ISIS ``NAC_PHO_LROC_Empirical`` file, parsed (a mapping).

        ``PhotometricModel`` keywords outside its ``Algorithm`` group (``Units``) apply to
        the group, as ISIS's profiles merge them; the first ``Algorithm`` group is used.

        Raises
        ------
        ValueError
            Missing objects or non-numeric terms.
        """
        try:
            pho = doc["PhotometricModel"]
            algo = pho["Algorithm"]
        except (KeyError, TypeError):
            raise ValueError("no PhotometricModel object with an Algorithm group") from None
        merged = {k: v for k, v in pho.items() if k != "Algorithm"}
        merged.update(algo)
        if str(merged.get("Name", "")).upper() != "LROC_EMPIRICAL":
            raise ValueError(f"algorithm {merged.get('Name')!r} is not LROC_Empirical")
        norm = {}
        if "NormalizationModel" in doc:
            norm = {k.lower(): v for k, v in doc["NormalizationModel"].get("Algorithm",
                                                                            {}).items()}
        inc = float(norm.get("incref", 30.0))
        try:
            return cls(
                a_terms=tuple(float(merged.get(f"A{k}", 0.0)) for k in range(4)),
                b_terms=tuple(float(merged.get(f"B{k}", 0.0)) for k in range(7)),
                algorithm_version=int(merged.get("AlgorithmVersion", 0)),
                phase_in_degrees=str(merged.get("Units", "Radians")).lower() == "degrees",
                incidence_ref_deg=inc, emission_ref_deg=float(norm.get("emaref", 0.0)),
                phase_ref_deg=float(norm.get("pharef", inc)),
                band_center_nm=(float(merged["BandBinCenter"]) if "BandBinCenter" in merged
                                else None))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"bad LROC empirical term: {exc}") from None


def lroc_empirical(incidence_deg, emission_deg, phase_deg, *,
                   params: LrocEmpiricalParameters) -> np.ndarray:
    """The LROC empirical function F(i, e, g).

    Parameters
    ----------
    incidence_deg, emission_deg, phase_deg : array_like
        Angles, degrees (broadcastable).
    params : LrocEmpiricalParameters

    Returns
    -------
    ndarray
        F, dimensionless (I/F of the model), the broadcast shape.
    """
    i = np.asarray(incidence_deg, dtype=float)
    e = np.asarray(emission_deg, dtype=float)
    g = np.asarray(phase_deg, dtype=float)
    i = np.where(i == 0.0, 1e-11, i)
    e = np.where(e == 0.0, 1e-11, e)
    mu0, mu = np.cos(np.radians(i)), np.cos(np.radians(e))
    alpha = g if params.phase_in_degrees else np.radians(g)
    if params.algorithm_version == 2019:
        b = params.b_terms
        return mu0 / (mu + mu0) * np.exp(b[0] + b[1] * alpha * alpha + b[2] * alpha
                                         + b[3] * np.sqrt(alpha) + b[4] * mu + b[5] * mu0
                                         + b[6] * mu0 * mu0)
    a = params.a_terms
    return np.exp(a[0] + a[1] * alpha + a[2] * mu + a[3] * mu0)


def lronacpho_correction(image, incidence_deg, emission_deg, phase_deg, *,
                         params: LrocEmpiricalParameters) -> np.ndarray:
    """``lronacpho``: the image scaled to the reference geometry.

    Parameters
    ----------
    image : array_like
        I/F values (any shape); NaN stays NaN.
    incidence_deg, emission_deg, phase_deg : array_like
        The pixels' angles, degrees (broadcastable with ``image``).
    params : LrocEmpiricalParameters

    Returns
    -------
    ndarray
        ``image F(i_ref, e_ref, g_ref) / F(i, e, g)``.
    """
    ref = lroc_empirical(params.incidence_ref_deg, params.emission_ref_deg,
                         params.phase_ref_deg, params=params)
    f = lroc_empirical(incidence_deg, emission_deg, phase_deg, params=params)
    return np.asarray(image, dtype=float) * (ref / f)
