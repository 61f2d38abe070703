"""SPICE kernels read through spiceypy: an instrument's camera, pose and Sun at a time.

:func:`spice_geometry` loads a metakernel or a list of kernels (LSK, SCLK, FK, IK, SPK, CK,
PCK: whatever they are, SPICE tells them apart), reads the frame camera from the
instrument kernel, the camera's position from the SPK, its attitude through the frame chain
(CK, FK) and the Sun's direction from the SPK, all in MOON_ME, and unloads the kernels again.
:func:`sidecar_from_geometry` turns that into a ``selenofix.image/1`` document.

Conventions (docs/your-own-images.md):

* the camera frame is the IK's instrument frame (``INS<id>_FOV_FRAME``): +x along samples,
  +y along lines, the boresight towards +z. ``fx = FOCAL_LENGTH / PIXEL_PITCH`` (both mm; a
  pitch of two values gives fx and fy). The boresight's pixel is ``BORESIGHT_SAMPLE`` and
  ``BORESIGHT_LINE`` (or ``CCD_CENTER``; else the CCD's middle), in the IK's pixel numbers,
  whose first pixel's centre is ``first_pixel`` (1 in ISIS and most NAIF IKs); the principal
  point is where the frame's +z lands.
* the camera's position is geometric (no light-time correction), relative to the Moon's
  centre, in MOON_ME, at the exposure's ephemeris time; the Sun's direction is the apparent
  one (``LT+S``) from the Moon's centre, as ISIS computes it.

Every failure (a missing file, an unknown instrument, a time outside the kernels' coverage,
a keyword the IK lacks) is an :class:`~pipeline.core.errors.InputError` of one line that
names the kernel or the keyword.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.core.errors import InputError

__all__ = ["SpiceGeometry", "spice_geometry", "sidecar_from_geometry", "WORLD_FRAME"]

#: The world frame of the sidecar: the Moon's mean-Earth/polar-axis frame, as NAIF's lunar
#: frame kernels (``moon_080317.tf``, ``moon_de440_*.tf``) name it.
WORLD_FRAME = "MOON_ME"


#: File name endings of binary kernels (SPK, CK, binary PCK, DSK), NAIF's habit.
_BINARY_SUFFIXES = (".bsp", ".bc", ".bpc", ".bds")
#: The kernel types whose coverage a position or an attitude in MOON_ME depends on.
_COVERAGE_KINDS = ("SPK", "CK", "PCK")


@dataclass(frozen=True)
class SpiceGeometry:
    """What the kernels say about one exposure.

    Attributes
    ----------
    time_utc : str
        ISO 8601 UTC with a trailing Z, milliseconds.
    et_tdb_s : float
        Ephemeris time, TDB seconds past J2000.
    instrument : str
        The instrument's NAIF name, ``instrument_id`` its code.
    instrument_id : int
    frame : str
        The instrument (camera) frame.
    observer : str
        The body whose position is the camera's (the spacecraft).
    camera : dict
        ``model, width, height, fx, fy, cx, cy`` (pixels; centre of the first pixel 0.5).
    position_km : ndarray, shape (3,)
        Camera centre, MOON_ME, km.
    cam_from_world_rotation : ndarray, shape (3, 3)
        Rotation MOON_ME -> camera frame.
    sun_direction : ndarray, shape (3,)
        Unit vector from the Moon's centre towards the Sun, MOON_ME.
    ik : dict
        Every ``INS<id>_*`` keyword of the kernel pool (name without the prefix -> values).
    kernels : tuple of str
        The files loaded, in order (a metakernel's own files included).
    """

    time_utc: str
    et_tdb_s: float
    instrument: str
    instrument_id: int
    frame: str
    observer: str
    camera: dict
    position_km: np.ndarray
    cam_from_world_rotation: np.ndarray
    sun_direction: np.ndarray
    ik: dict = field(default_factory=dict)
    kernels: tuple[str, ...] = ()


def _one_line(exc) -> str:
    """A SpiceyError as one line: its short code and its long message."""
    text = " ".join(str(getattr(exc, "long", "") or exc).split())
    short = str(getattr(exc, "short", "") or "").strip()
    return f"{short} {text}".strip() if short and short not in text else text


@contextmanager
def _loaded(kernels: Sequence[str | Path]) -> Iterator[list[str]]:
    """Load ``kernels`` into an empty kernel pool; clear it on the way out."""
    import spiceypy as sp
    from spiceypy.utils.exceptions import SpiceyError

    paths = [Path(k) for k in kernels]
    if not paths:
        raise InputError(None, "no kernel given (a metakernel or a list of kernels)")
    for p in paths:
        if not p.is_file():
            raise InputError(p, "no such kernel file")
    sp.kclear()
    try:
        for p in paths:
            try:
                sp.furnsh(str(p))
            except SpiceyError as exc:
                raise InputError(p, f"cannot load the kernel: {_one_line(exc)}") from None
            if p.suffix.lower() in _BINARY_SUFFIXES and sp.kinfo(str(p))[0] == "TEXT":
                raise InputError(p, "is not a SPICE binary kernel (no DAF/DAS header), "
                                    f"though its name ends {p.suffix}")
        loaded = [sp.kdata(i, "ALL")[0] for i in range(sp.ktotal("ALL"))]
        yield loaded
    finally:
        sp.kclear()


def _loaded_of_kind(kind: str) -> list[str]:
    import spiceypy as sp

    return [Path(sp.kdata(i, kind)[0]).name for i in range(sp.ktotal(kind))]


def _pool(name: str) -> list | None:
    """The values of a kernel-pool variable, None when it is not set."""
    import spiceypy as sp

    n, kind = _pool_info(name)
    if n == 0:
        return None
    if kind == "C":
        return list(sp.gcpool(name, 0, n))
    return [float(v) for v in sp.gdpool(name, 0, n)]


def _pool_info(name: str) -> tuple[int, str]:
    import spiceypy as sp
    from spiceypy.utils.exceptions import SpiceyError

    try:
        n, kind = sp.dtpool(name)
    except SpiceyError:  # spiceypy raises NotFoundError for an absent variable
        return 0, ""
    return int(n), str(kind)


def _ik_keywords(inst_id: int) -> dict:
    import spiceypy as sp
    from spiceypy.utils.exceptions import SpiceyError

    prefix = f"INS{inst_id}_"
    try:
        names = sp.gnpool(f"{prefix}*", 0, 1000)
    except SpiceyError:
        return {}
    out = {}
    for name in sorted(names):
        values = _pool(name)
        out[name.removeprefix(prefix)] = values[0] if values and len(values) == 1 else values
    return out


def _instrument(name: str) -> tuple[int, str]:
    """The NAIF code and name of an instrument given by name or code."""
    import spiceypy as sp
    from spiceypy.utils.exceptions import SpiceyError

    text = str(name).strip()
    if re.fullmatch(r"[+-]?\d+", text):
        code = int(text)
        try:
            return code, sp.bodc2n(code)
        except SpiceyError:
            return code, text
    try:
        return int(sp.bodn2c(text)), text.upper()
    except SpiceyError:
        iks = ", ".join(_loaded_of_kind("TEXT")) or "none"
        raise InputError(None, f"unknown instrument {text!r}: no NAIF code for it in the "
                               f"kernels (text kernels loaded: {iks}); give the name the FK "
                               "or IK defines (NAIF_BODY_NAME) or its code") from None


def _observer_of(inst_id: int) -> str:
    """The spacecraft of an instrument: NAIF codes it as the instrument's code // 1000."""
    import spiceypy as sp
    from spiceypy.utils.exceptions import SpiceyError

    sc = int(inst_id / 1000)  # towards zero: -85600 -> -85
    try:
        return sp.bodc2n(sc)
    except SpiceyError:
        return str(sc)


def _camera(inst_id: int, ik: dict, *, first_pixel: float) -> tuple[dict, str]:
    """The frame camera of the IK and the instrument frame's name."""
    import spiceypy as sp
    from spiceypy.utils.exceptions import SpiceyError

    try:
        _, frame, bsight, _, _ = sp.getfov(inst_id, 8)
    except SpiceyError as exc:
        raise InputError(None, f"instrument {inst_id}: no field of view in the kernels "
                               f"(INS{inst_id}_FOV_FRAME, _FOV_SHAPE, _BORESIGHT ... of its "
                               f"IK): {_one_line(exc)}") from None
    missing = [k for k in ("FOCAL_LENGTH", "PIXEL_PITCH", "PIXEL_SAMPLES", "PIXEL_LINES")
               if ik.get(k) is None]
    if missing:
        raise InputError(None, f"instrument {inst_id}: its IK lacks "
                               f"{', '.join(f'INS{inst_id}_{k}' for k in missing)}")
    pitch = np.atleast_1d(np.asarray(ik["PIXEL_PITCH"], float))
    focal = float(np.atleast_1d(ik["FOCAL_LENGTH"])[0])
    width = int(round(float(np.atleast_1d(ik["PIXEL_SAMPLES"])[0])))
    height = int(round(float(np.atleast_1d(ik["PIXEL_LINES"])[0])))
    if not (focal > 0 and np.all(pitch > 0) and width > 0 and height > 0):
        raise InputError(None, f"instrument {inst_id}: FOCAL_LENGTH, PIXEL_PITCH, "
                               "PIXEL_SAMPLES and PIXEL_LINES must be positive")
    fx = focal / float(pitch[0])
    fy = focal / float(pitch[-1])
    if ik.get("BORESIGHT_SAMPLE") is not None and ik.get("BORESIGHT_LINE") is not None:
        s_b, l_b = float(ik["BORESIGHT_SAMPLE"]), float(ik["BORESIGHT_LINE"])
        u_b, v_b = s_b - first_pixel + 0.5, l_b - first_pixel + 0.5
    elif isinstance(ik.get("CCD_CENTER"), list) and len(ik["CCD_CENTER"]) == 2:
        s_b, l_b = (float(v) for v in ik["CCD_CENTER"])
        u_b, v_b = s_b - first_pixel + 0.5, l_b - first_pixel + 0.5
    else:
        u_b, v_b = 0.5 * width, 0.5 * height
    b = np.asarray(bsight, float)
    if not b[2] > 0:
        raise InputError(None, f"instrument {inst_id}: its boresight {b.tolist()} does not "
                               f"point along +z of {frame}")
    cx, cy = u_b - fx * b[0] / b[2], v_b - fy * b[1] / b[2]
    return ({"model": "pinhole", "width": width, "height": height,
             "fx": fx, "fy": fy, "cx": float(cx), "cy": float(cy)}, frame)


def _utc_to_et(time_utc: str) -> float:
    import spiceypy as sp
    from spiceypy.utils.exceptions import SpiceyError

    if not _loaded_of_kind("TEXT") or _pool_info("DELTET/DELTA_AT")[0] == 0:
        raise InputError(None, "no leapseconds kernel (LSK, e.g. naif0012.tls) among the "
                               "kernels: UTC cannot be converted")
    text = str(time_utc).strip()
    text = text[:-1] if text.upper().endswith("Z") else text
    try:
        return float(sp.str2et(text))
    except SpiceyError as exc:
        raise InputError(None, f"time {time_utc!r}: {_one_line(exc)}") from None


def _spice_call(what: str, kinds: Sequence[str], fn, *args):
    """``fn(*args)``; a SpiceyError becomes one line naming ``what`` and the loaded kernels
    of ``kinds`` (those whose coverage it depends on)."""
    from spiceypy.utils.exceptions import SpiceyError

    try:
        return fn(*args)
    except SpiceyError as exc:
        files = "; ".join(f"{k}: {', '.join(_loaded_of_kind(k)) or 'none'}" for k in kinds)
        raise InputError(None, f"{what}: {_one_line(exc)} (loaded {files})") from None


def spice_geometry(kernels: Sequence[str | Path], *, instrument: str, time_utc: str,
                   first_pixel: float = 1.0, sun_abcorr: str = "LT+S",
                   observer: str | None = None) -> SpiceGeometry:
    """The camera, pose and Sun of ``instrument`` at ``time_utc`` from SPICE kernels.

    Parameters
    ----------
    kernels : sequence of path
        A metakernel, kernels, or both; loaded in order into an empty kernel pool, which is
        cleared again before returning.
    instrument : str
        NAIF name (e.g. ``LRO_LROCNACL``) or code (``-85600``) of a frame camera.
    time_utc : str
        UTC of the exposure (ISO 8601, a trailing Z accepted; any form SPICE's ``str2et``
        reads).
    first_pixel : float, optional
        The IK's number of the first pixel's centre (1: ISIS and most NAIF IKs; 0 for IKs
        that count from zero). Default 1.
    sun_abcorr : str, optional
        SPICE aberration correction of the Sun's direction. Default ``"LT+S"``.
    observer : str, optional
        The body whose SPK gives the camera's position. Default: the instrument's
        spacecraft (its code // 1000, as NAIF numbers instruments).

    Returns
    -------
    SpiceGeometry

    Raises
    ------
    InputError
        One line naming the kernel or keyword at fault: a missing or unreadable kernel, an
        unknown instrument, an IK without the camera's keywords, no leapseconds kernel, a
        time outside the SPK's or CK's coverage, no MOON_ME frame.
    """
    import spiceypy as sp

    with _loaded(kernels) as loaded:
        et = _utc_to_et(time_utc)
        inst_id, inst_name = _instrument(instrument)
        ik = _ik_keywords(inst_id)
        camera, frame = _camera(inst_id, ik, first_pixel=first_pixel)
        if sp.namfrm(WORLD_FRAME) == 0:
            raise InputError(None, f"frame {WORLD_FRAME} is not defined by the kernels: load "
                                   "the Moon's frame kernel (moon_080317.tf or "
                                   "moon_de440_*.tf) and its PCK (moon_pa_*.bpc)")
        body = observer or _observer_of(inst_id)
        utc = sp.et2utc(et, "ISOC", 3) + "Z"
        pos, _ = _spice_call(f"position of {body} at {utc}", _COVERAGE_KINDS,
                             sp.spkpos, body, et, WORLD_FRAME, "NONE", "MOON")
        rot = _spice_call(f"attitude of {frame} in {WORLD_FRAME} at {utc}", _COVERAGE_KINDS,
                          sp.pxform, WORLD_FRAME, frame, et)
        sun, _ = _spice_call(f"position of the Sun at {utc}", _COVERAGE_KINDS,
                             sp.spkpos, "SUN", et, WORLD_FRAME, sun_abcorr, "MOON")
    sun = np.asarray(sun, float)
    return SpiceGeometry(time_utc=utc, et_tdb_s=et, instrument=inst_name,
                         instrument_id=inst_id, frame=frame, observer=body, camera=camera,
                         position_km=np.asarray(pos, float),
                         cam_from_world_rotation=np.asarray(rot, float),
                         sun_direction=sun / np.linalg.norm(sun), ik=ik,
                         kernels=tuple(loaded))


def sidecar_from_geometry(geo: SpiceGeometry, *, image_id: str, position_sigma_km: float,
                          attitude_sigma_deg: float, extra: dict | None = None) -> dict:
    """A ``selenofix.image/1`` document of the kernels' pose as the prior.

    Parameters
    ----------
    geo : SpiceGeometry
    image_id : str
    position_sigma_km, attitude_sigma_deg : float
        1-sigma of the prior (km; deg): how far the kernels' pose may be off.
    extra : dict, optional
        Further top-level keys (kept by the sidecar reader).

    Returns
    -------
    dict
        With a ``source.spice`` block naming the kernels, the instrument, its frame, the
        ephemeris time and the IK's keywords.
    """
    doc = {
        "schema": "selenofix.image/1",
        "image_id": image_id,
        "time_utc": geo.time_utc,
        "camera": dict(geo.camera),
        "prior": {"frame": WORLD_FRAME, "position_km": geo.position_km.tolist(),
                  "position_sigma_km": float(position_sigma_km),
                  "cam_from_world_rotation": geo.cam_from_world_rotation.tolist(),
                  "attitude_sigma_deg": float(attitude_sigma_deg)},
        "sun": {"frame": WORLD_FRAME, "direction": geo.sun_direction.tolist()},
        "source": {"pose_source": "SPICE kernels (SPK, CK, FK), selenofix sidecar",
                   "spice": {"kernels": [Path(k).name for k in geo.kernels],
                             "instrument": geo.instrument,
                             "instrument_id": geo.instrument_id, "frame": geo.frame,
                             "observer": geo.observer, "et_tdb_s": geo.et_tdb_s,
                             "ik": geo.ik}},
    }
    doc.update(extra or {})
    return doc
