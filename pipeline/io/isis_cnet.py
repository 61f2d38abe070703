"""An ISIS control network (PVL, version 5) of identified catalogue craters.

Each point is a catalogue crater at the 3-D point the fix used (its centre raised to the rim
plane, ME metres), ``Constrained`` by the catalogue's error model as an a-priori covariance
(m^2, the upper triangle ``xx, xy, xz, yy, yz, zz``); each measure is that crater in one image:
the detected centre with the rim-ellipse offset removed, in ISIS pixels (1-based, the centre
of the first pixel at 1.0: ``sample = u + 0.5``), with the detection noise as its sigmas. The
keywords are those ISIS's own PVL reader takes (``ControlPointV0005``); ``cnetpvl2bin`` turns
the file into a binary network for ``jigsaw``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Measure", "ControlPoint", "control_network_pvl"]


@dataclass(frozen=True)
class Measure:
    """One image's measure of a point: ISIS serial number, 1-based sample/line, sigmas (px)."""

    serial: str
    sample: float
    line: float
    sample_sigma: float
    line_sigma: float
    date_time: str


@dataclass
class ControlPoint:
    """A constrained ground point, ME metres, with its a-priori covariance (3, 3) m^2."""

    point_id: str
    xyz_m: np.ndarray
    cov_m2: np.ndarray
    measures: list[Measure] = field(default_factory=list)


def _q(text: str) -> str:
    text = str(text)
    if '"' in text or "\n" in text:
        raise ValueError(f"a PVL string cannot hold quotes or newlines: {text!r}")
    return f'"{text}"'


def _f(x: float) -> str:
    x = float(x)
    if not np.isfinite(x):
        raise ValueError(f"a control network value must be finite, got {x}")
    return repr(x)


def control_network_pvl(points: list[ControlPoint], *, network_id: str, description: str,
                        created: str, chooser: str, source_file: str,
                        target: str = "Moon") -> str:
    """The PVL text of a control network.

    Parameters
    ----------
    points : list of ControlPoint
        Each with at least one measure; ``xyz_m`` (3,) and ``cov_m2`` (3, 3) symmetric.
    network_id, description, chooser : str
        ``NetworkId``, ``Description``, and the ``ChooserName`` of every point and measure.
    created : str
        ``Created`` / ``LastModified`` and every point's ``DateTime`` (ISIS form
        ``YYYY-MM-DDTHH:MM:SS``).
    source_file : str
        ``AprioriXYZSourceFile`` of every point (the catalogue).
    target : str, optional

    Returns
    -------
    str
        Ending with ``End`` and a newline.
    """
    out = ["Object = ControlNetwork", f"  NetworkId    = {_q(network_id)}",
           f"  TargetName   = {target}", "  UserName     = selenofix",
           f"  Created      = {created}", f"  LastModified = {created}",
           f"  Description  = {_q(description)}", "  Version      = 5", ""]
    for p in points:
        xyz = np.asarray(p.xyz_m, dtype=float)
        cov = np.asarray(p.cov_m2, dtype=float)
        if xyz.shape != (3,) or cov.shape != (3, 3) or not np.allclose(cov, cov.T):
            raise ValueError(f"point {p.point_id}: xyz_m must be (3,) and cov_m2 a symmetric "
                             f"(3, 3), got {xyz.shape} and {cov.shape}")
        if not p.measures:
            raise ValueError(f"point {p.point_id} has no measure")
        upper = ", ".join(_f(cov[i, j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2),
                                                      (2, 2)))
        out += ["  Object = ControlPoint", "    PointType               = Constrained",
                f"    PointId                 = {_q(p.point_id)}",
                f"    ChooserName             = {_q(chooser)}",
                f"    DateTime                = {created}",
                "    AprioriXYZSource        = Reference",
                f"    AprioriXYZSourceFile    = {_q(source_file)}",
                f"    AprioriX                = {_f(xyz[0])} <meters>",
                f"    AprioriY                = {_f(xyz[1])} <meters>",
                f"    AprioriZ                = {_f(xyz[2])} <meters>",
                f"    AprioriCovarianceMatrix = ({upper})", ""]
        for m in p.measures:
            out += ["    Group = ControlMeasure", f"      SerialNumber = {_q(m.serial)}",
                    "      MeasureType  = RegisteredSubPixel",
                    f"      ChooserName  = {_q(chooser)}", f"      DateTime     = {m.date_time}",
                    f"      Sample       = {_f(m.sample)}", f"      Line         = {_f(m.line)}",
                    f"      SampleSigma  = {_f(m.sample_sigma)}",
                    f"      LineSigma    = {_f(m.line_sigma)}", "    End_Group", ""]
        out += ["  End_Object", ""]
    out += ["End_Object", "End"]
    return "\n".join(out) + "\n"
