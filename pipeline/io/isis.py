"""Read ISIS3 cubes: the PVL label, the binary SPICE tables, and the pose in MOON_ME.

An ISIS3 cube (``spiceinit``-ed) keeps its navigation in binary tables after the image data:
``InstrumentPointing`` (quaternions J2000 -> instrument), ``InstrumentPosition`` (spacecraft
relative to the target, J2000, km), ``BodyRotation`` (quaternions J2000 -> the body's
time-dependent frame, here MOON_PA, plus a constant rotation to the body frame
``BODY_FRAME_CODE``, here MOON_ME) and ``SunPosition`` (Sun relative to the target, J2000, km).
Each table is described in the label (``StartByte`` 1-based, ``Bytes``, ``Records``,
``ByteOrder``, ``Field`` groups). This module reads them with numpy, interpolates them at the
exposure time, and composes::

    X_me   = C_body  Q(q_body)  X_j2000          (C_body: BodyRotation ConstantRotation)
    X_isis = C_inst  Q(q_inst)  X_j2000          (C_inst: identity unless ConstantFrames)
    X_cam  = diag(-1, 1, -1) X_isis              (ISIS Apollo Metric frame -> project frame)

so ``cam_from_world = diag(-1,1,-1) C_inst Q(q_inst) Q(q_body)^T C_body^T`` and the centre
``C = C_body Q(q_body) p_j2000``. ``Q(q)`` is SPICE's ``q2m`` (scalar first).
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.errors import InputError
from pipeline.geometry.camera import Pose

__all__ = [
    "read_label",
    "read_table",
    "utc_to_et",
    "quat_to_matrix",
    "interpolate_table",
    "CubeGeometry",
    "read_cube_geometry",
    "geometry_from_isd",
    "read_control_network",
    "isis_time_string",
    "read_linescan_camera",
    "read_pvl_file",
    "instrument_id",
    "LINESCAN_INSTRUMENTS",
    "read_pushframe_camera",
    "PUSHFRAME_INSTRUMENTS",
]

_FIELD_TYPES = {"Double": "f8", "Integer": "i4", "Real": "f4", "Text": "S", "Byte": "u1"}

# NAIF leap seconds (DELTA_AT, seconds) from each date on; 9 s before 1972 as SPICE's LSK does.
_LEAP_SECONDS = [
    ("1972-01-01", 10), ("1972-07-01", 11), ("1973-01-01", 12), ("1974-01-01", 13),
    ("1975-01-01", 14), ("1976-01-01", 15), ("1977-01-01", 16), ("1978-01-01", 17),
    ("1979-01-01", 18), ("1980-01-01", 19), ("1981-07-01", 20), ("1982-07-01", 21),
    ("1983-07-01", 22), ("1985-07-01", 23), ("1988-01-01", 24), ("1990-01-01", 25),
    ("1991-01-01", 26), ("1992-07-01", 27), ("1993-07-01", 28), ("1994-07-01", 29),
    ("1996-01-01", 30), ("1997-07-01", 31), ("1999-01-01", 32), ("2006-01-01", 33),
    ("2009-01-01", 34), ("2012-07-01", 35), ("2015-07-01", 36), ("2017-01-01", 37),
]
_J2000_UTC_NAIVE = datetime(2000, 1, 1, 12, 0, 0, tzinfo=UTC)


def utc_to_et(time_utc: str) -> float:
    """UTC -> ephemeris time (TDB seconds past J2000), as SPICE ``str2et`` with naif0010+.

    ``ET = (UTC calendar seconds past 2000-01-01T12:00:00) + DELTA_AT + 32.184 + K sin E``
    with NAIF's LSK constants (K = 1.657e-3 s, EB = 1.671e-2, M0 = 6.239996,
    M1 = 1.99096871e-7 rad/s). Agrees with SPICE to ~1e-6 s (the LSK's own approximation).

    Parameters
    ----------
    time_utc : str
        ISO 8601, e.g. ``1971-07-31T01:25:02.243`` (a trailing ``Z`` is accepted).

    Returns
    -------
    float
        Seconds past J2000 TDB.
    """
    text = str(time_utc).strip().rstrip("Z").replace(" ", "T")
    try:
        t = datetime.fromisoformat(text)
    except ValueError:
        raise InputError(None, f"not an ISO time: {time_utc!r}") from None
    t = t.replace(tzinfo=UTC) if t.tzinfo is None else t.astimezone(UTC)
    delta_at = 9
    for date, value in _LEAP_SECONDS:
        if t >= datetime.fromisoformat(date).replace(tzinfo=UTC):
            delta_at = value
    tai = (t - _J2000_UTC_NAIVE).total_seconds() + delta_at
    et = tai + 32.184
    for _ in range(3):
        m = 6.239996 + 1.99096871e-7 * et
        e = m + 1.671e-2 * np.sin(m)
        et = tai + 32.184 + 1.657e-3 * np.sin(e)
    return float(et)


def read_label(path: str | Path) -> dict:
    """Parse the PVL label of an ISIS3 cube (attached) or of a detached ``.pvl``/``.lbl``.

    Returns
    -------
    dict
        The label as nested ``pvl`` mappings (keyword -> value; units kept as Quantity).

    Raises
    ------
    InputError
        When the file is missing or its label cannot be parsed.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    with open(path, "rb") as fh:
        head = fh.read(4 * 1024 * 1024)
    m = re.search(rb"(?m)^End\s*$", head)
    text = head[: m.end()] if m else head
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PendingDeprecationWarning)  # pvl's Units class
            import pvl

            return pvl.loads(text.decode("latin-1"))
    except Exception as exc:  # pvl raises several parser exceptions
        raise InputError(path, f"cannot parse the ISIS label ({type(exc).__name__})") from None


def _objects(label, kind: str):
    for key, value in label.items():
        if key == kind:
            yield value


def read_table(path: str | Path, name: str, *, label: dict | None = None) -> dict[str, Any]:
    """Read one binary ISIS table attached to a cube.

    Parameters
    ----------
    path : str or Path
        The cube.
    name : str
        Table name, e.g. ``"InstrumentPointing"``.
    label : dict, optional
        The parsed label (read when omitted).

    Returns
    -------
    dict
        ``{"fields": {name: ndarray (Records,) or (Records, Size)}, "keywords": {...}}``;
        text fields are decoded and stripped.

    Raises
    ------
    InputError
        When the table is missing or the file too short.
    """
    path = Path(path)
    label = read_label(path) if label is None else label
    obj = next((t for t in _objects(label, "Table") if t.get("Name") == name), None)
    if obj is None:
        raise InputError(path, f"no table {name!r} in the label (was the cube spiceinit-ed?)")
    order = "<" if str(obj.get("ByteOrder", "Lsb")).lower() == "lsb" else ">"
    descr = []
    for fld in obj.getall("Field") if hasattr(obj, "getall") else [obj["Field"]]:
        ftype, size = str(fld["Type"]), int(fld["Size"])
        if ftype not in _FIELD_TYPES:
            raise InputError(path, f"table {name}: unknown field type {ftype}")
        code = _FIELD_TYPES[ftype]
        if code == "S":
            descr.append((str(fld["Name"]), f"S{size}"))
        elif code == "u1":
            descr.append((str(fld["Name"]), "u1", (size,)) if size > 1 else
                         (str(fld["Name"]), "u1"))
        else:
            dt = order + code
            descr.append((str(fld["Name"]), dt, (size,)) if size > 1 else
                         (str(fld["Name"]), dt))
    dtype = np.dtype(descr)
    start, nbytes, records = int(obj["StartByte"]) - 1, int(obj["Bytes"]), int(obj["Records"])
    if dtype.itemsize * records != nbytes:
        raise InputError(path, f"table {name}: {records} records of {dtype.itemsize} bytes != "
                         f"Bytes = {nbytes}")
    with open(path, "rb") as fh:
        fh.seek(start)
        raw = fh.read(nbytes)
    if len(raw) != nbytes:
        raise InputError(path, f"table {name}: file too short")
    arr = np.frombuffer(raw, dtype=dtype, count=records)
    fields = {}
    for fname in dtype.names:
        col = arr[fname]
        if col.dtype.kind == "S":
            fields[fname] = np.array([v.decode("latin-1").rstrip("\x00 ") for v in col])
        else:
            native = float if col.dtype.kind == "f" else col.dtype.newbyteorder("=")
            fields[fname] = col.astype(native)
    keywords = {k: v for k, v in obj.items() if k != "Field"}
    return {"fields": fields, "keywords": keywords}


def quat_to_matrix(q) -> np.ndarray:
    """SPICE ``q2m``: unit quaternion (q0 scalar first, ..., 4) -> rotation matrix (..., 3, 3).

    For a C-kernel quaternion the matrix takes reference-frame components to instrument-frame
    components: ``X_inst = M @ X_ref``.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternions must have shape (..., 4), got {q.shape}")
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (q2 * q2 + q3 * q3)
    m[..., 0, 1] = 2 * (q1 * q2 - q0 * q3)
    m[..., 0, 2] = 2 * (q1 * q3 + q0 * q2)
    m[..., 1, 0] = 2 * (q1 * q2 + q0 * q3)
    m[..., 1, 1] = 1 - 2 * (q1 * q1 + q3 * q3)
    m[..., 1, 2] = 2 * (q2 * q3 - q0 * q1)
    m[..., 2, 0] = 2 * (q1 * q3 - q0 * q2)
    m[..., 2, 1] = 2 * (q2 * q3 + q0 * q1)
    m[..., 2, 2] = 1 - 2 * (q1 * q1 + q2 * q2)
    return m


def interpolate_table(et_records, values, et: float, *, kind: str = "linear",
                      max_extrapolation_s: float = 1.0) -> np.ndarray:
    """Interpolate a SPICE cache at ``et``.

    Parameters
    ----------
    et_records : array_like, shape (N,)
        Record times, s past J2000 TDB (increasing).
    values : array_like, shape (N, K)
        Positions (K = 3) or quaternions (K = 4, scalar first).
    et : float
        Time, s.
    kind : {"linear", "quaternion"}
        Linear interpolation of positions; spherical-linear (slerp) of quaternions.
    max_extrapolation_s : float
        How far outside the records a single- or multi-record table may be used, s.

    Returns
    -------
    ndarray, shape (K,)

    Raises
    ------
    ValueError
        When ``et`` lies further than ``max_extrapolation_s`` outside the records.
    """
    t = np.asarray(et_records, dtype=float).reshape(-1)
    v = np.asarray(values, dtype=float).reshape(t.size, -1)
    if et < t[0] - max_extrapolation_s or et > t[-1] + max_extrapolation_s:
        raise ValueError(f"et {et:.3f} is outside the table ({t[0]:.3f} .. {t[-1]:.3f})")
    if t.size == 1:
        return v[0].copy()
    i = int(np.clip(np.searchsorted(t, et) - 1, 0, t.size - 2))
    w = (et - t[i]) / (t[i + 1] - t[i])
    if kind == "linear":
        return (1 - w) * v[i] + w * v[i + 1]
    if kind != "quaternion":
        raise ValueError(f"unknown kind {kind!r}")
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_quat(v[i:i + 2][:, [1, 2, 3, 0]])
    q = Slerp([0.0, 1.0], rots)([float(np.clip(w, 0.0, 1.0))]).as_quat()[0]
    q = q[[3, 0, 1, 2]]
    return q if np.dot(q, v[i]) >= 0 else -q


@dataclass
class CubeGeometry:
    """Exposure geometry of one Apollo Metric cube (or ISD), in J2000 and in MOON_ME.

    Attributes
    ----------
    et : float
        Exposure time, s past J2000 TDB.
    time_utc : str
        The label's StartTime (the shutter centre for the Apollo Metric camera).
    position_j2000_km : ndarray (3,)
        Spacecraft relative to the Moon's centre, J2000.
    inst_from_j2000 : ndarray (3, 3)
        ISIS instrument frame from J2000.
    pa_from_j2000 : ndarray (3, 3)
        Body time-dependent frame (MOON_PA) from J2000.
    me_from_pa : ndarray (3, 3)
        BodyRotation ConstantRotation (MOON_ME from MOON_PA).
    sun_position_j2000_km : ndarray (3,) or None
    naif_keywords : dict
        The label's NaifKeywords (camera constants).
    alpha_cube : dict
        The label's AlphaCube group (the full scan when absent).
    width, height : int
        Size of the cube, px.
    ik_code : int
        NAIF instrument code.
    source : dict
        Where the geometry came from.
    velocity_j2000_km_s : ndarray (3,) or None
        Spacecraft velocity relative to the Moon, J2000, km/s (InstrumentPosition table).
    """

    et: float
    time_utc: str
    position_j2000_km: np.ndarray
    inst_from_j2000: np.ndarray
    pa_from_j2000: np.ndarray
    me_from_pa: np.ndarray
    sun_position_j2000_km: np.ndarray | None
    naif_keywords: dict
    alpha_cube: dict
    width: int
    height: int
    ik_code: int = -915240
    source: dict = field(default_factory=dict)
    velocity_j2000_km_s: np.ndarray | None = None

    @property
    def me_from_j2000(self) -> np.ndarray:
        """(3, 3): MOON_ME from J2000."""
        return self.me_from_pa @ self.pa_from_j2000

    @property
    def position_me_km(self) -> np.ndarray:
        """Camera centre in MOON_ME, km."""
        return self.me_from_j2000 @ self.position_j2000_km

    @property
    def pose(self) -> Pose:
        """``cam_from_world`` in MOON_ME (project camera frame)."""
        from pipeline.geometry.apollo_metric import CAM_FROM_ISIS_INSTRUMENT

        R = CAM_FROM_ISIS_INSTRUMENT @ self.inst_from_j2000 @ self.me_from_j2000.T
        return Pose.from_center(R, self.position_me_km)

    @property
    def sun_direction_me(self) -> np.ndarray | None:
        """Unit vector from the Moon's centre to the Sun, MOON_ME."""
        if self.sun_position_j2000_km is None:
            return None
        s = self.me_from_j2000 @ self.sun_position_j2000_km
        return s / np.linalg.norm(s)

    def camera(self, *, width: int | None = None, height: int | None = None, alpha_cube=None):
        """The Apollo Metric camera of this cube, or of another rendering of the same scan.

        Parameters
        ----------
        width, height : int, optional
            Size of another rendering of the *whole* scan (e.g. the 1012 px PNG): its
            AlphaCube is then ``AlphaCube.full_frame(width, height)``.
        alpha_cube : AlphaCube, optional
            Any other rendering's AlphaCube (overrides width/height).
        """
        from pipeline.geometry.apollo_metric import AlphaCube, ApolloMetricCamera

        if alpha_cube is None and width is not None:
            a = AlphaCube.from_dict(self.alpha_cube)
            alpha_cube = AlphaCube.full_frame(width, height or width, samples=a.alpha_samples,
                                              lines=a.alpha_lines)
        alpha = alpha_cube if alpha_cube is not None else AlphaCube.from_dict(self.alpha_cube)
        return ApolloMetricCamera.from_naif_keywords(self.naif_keywords, alpha,
                                                     ik_code=self.ik_code)


def isis_time_string(value) -> str:
    """An ISIS label time (``pvl`` gives a datetime) as ``YYYY-MM-DDTHH:MM:SS.sss``."""
    if isinstance(value, datetime):
        if value.tzinfo is not None:
            value = value.astimezone(UTC).replace(tzinfo=None)
        return value.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3]
    return str(value).strip()


def isis_serial_number(instrument: dict) -> str | None:
    """The ISIS serial number of an Apollo Metric cube from its label's ``Instrument`` group.

    ISIS's Apollo translation: ``SpacecraftName`` without its space, ``InstrumentId`` and
    ``StartTime``, joined by ``/`` (``APOLLO15/METRIC/1971-07-31T14:00:53.547``); control
    network measures name their cube by it. None for other instruments, whose serial numbers
    ISIS builds from other keywords.
    """
    craft = instrument.get("SpacecraftName")
    inst = instrument.get("InstrumentId")
    start = instrument.get("StartTime")
    if craft is None or start is None or str(inst).strip().upper() != "METRIC":
        return None
    return f"{str(craft).replace(' ', '').upper()}/METRIC/{isis_time_string(start)}"


def _tuple(v) -> list:
    return list(v) if isinstance(v, list | tuple) else [v]


def _naif_dict(obj) -> dict:
    out = {}
    for k, v in obj.items():
        if isinstance(v, list | tuple):
            out[k] = [float(x) if isinstance(x, int | float) else x for x in v]
        else:
            out[k] = float(v) if isinstance(v, int | float) and not isinstance(v, bool) else v
    return out


def _constant_rotation(keywords: dict) -> np.ndarray:
    if "ConstantRotation" not in keywords:
        return np.eye(3)
    return np.asarray([float(v) for v in keywords["ConstantRotation"]]).reshape(3, 3)


def _cube_label(path: Path):
    """The label of an ISIS3 cube, its ``IsisCube`` object and its ``Instrument`` group."""
    label = read_label(path)
    cube = label.get("IsisCube")
    if cube is None:
        raise InputError(path, "not an ISIS3 cube (no IsisCube object)")
    return label, cube, cube.get("Instrument", {})


def _naif_keywords(label, path: Path):
    """The label's ``NaifKeywords`` object (written by spiceinit)."""
    naif_obj = label.get("NaifKeywords")
    if naif_obj is None:
        raise InputError(path, "label has no NaifKeywords (run spiceinit)")
    return naif_obj


def read_cube_geometry(path: str | Path, *, time_utc: str | None = None) -> CubeGeometry:
    """Read an spiceinit-ed ISIS3 framing-camera cube's geometry at its exposure time.

    Parameters
    ----------
    path : str or Path
        The ``.cub``.
    time_utc : str, optional
        Evaluate the tables at this time instead of the label's StartTime.

    Returns
    -------
    CubeGeometry

    Raises
    ------
    InputError
        Missing file, missing tables or keywords, or tables that do not cover the time.
    """
    path = Path(path)
    label, cube, inst = _cube_label(path)
    if str(inst.get("InstrumentId", "")).upper() != "METRIC":
        craft = " ".join(str(inst.get("SpacecraftName", "")).split())
        raise InputError(path, f"instrument {craft} {inst.get('InstrumentId', '?')} is not "
                               "one selenofix models as a frame camera (Apollo Metric); "
                               "LRO NAC cubes are read by read_linescan_camera, LRO WAC "
                               "cubes by read_pushframe_camera")
    start = time_utc or inst.get("StartTime")
    if start is None:
        raise InputError(path, "label has no Instrument.StartTime")
    start = isis_time_string(start)
    et = utc_to_et(start)
    naif = _naif_dict(_naif_keywords(label, path))
    dims = cube["Core"]["Dimensions"]
    alpha = dict(cube["AlphaCube"]) if "AlphaCube" in cube else {
        "AlphaSamples": int(dims["Samples"]), "AlphaLines": int(dims["Lines"]),
        "AlphaStartingSample": 0.5, "AlphaStartingLine": 0.5,
        "AlphaEndingSample": int(dims["Samples"]) + 0.5,
        "AlphaEndingLine": int(dims["Lines"]) + 0.5,
        "BetaSamples": int(dims["Samples"]), "BetaLines": int(dims["Lines"])}
    tables = {n: read_table(path, n, label=label)
              for n in ("InstrumentPointing", "InstrumentPosition", "BodyRotation")}
    try:
        sun = read_table(path, "SunPosition", label=label)
    except InputError:
        sun = None
    frame_code = int(naif.get("BODY_FRAME_CODE", 0))
    ik = int(cube.get("Kernels", {}).get("NaifFrameCode", -915240))
    try:
        geo = _compose(et, tables["InstrumentPointing"], tables["InstrumentPosition"],
                       tables["BodyRotation"], sun, frame_code)
    except ValueError as exc:
        raise InputError(path, str(exc)) from None
    return CubeGeometry(et=et, time_utc=start, naif_keywords=naif, alpha_cube=alpha,
                        width=int(dims["Samples"]), height=int(dims["Lines"]), ik_code=ik,
                        source={"cube": path.name, "table_et": geo.pop("table_et"),
                                "serial_number": isis_serial_number(inst)}, **geo)


def _compose(et, pointing, position, body, sun, body_frame_code) -> dict:
    pf, pk = pointing["fields"], pointing["keywords"]
    q_inst = interpolate_table(pf["ET"], np.c_[pf["J2000Q0"], pf["J2000Q1"], pf["J2000Q2"],
                                               pf["J2000Q3"]], et, kind="quaternion")
    inst = _constant_rotation(pk) @ quat_to_matrix(q_inst)
    xf = position["fields"]
    pos = interpolate_table(xf["ET"], np.c_[xf["J2000X"], xf["J2000Y"], xf["J2000Z"]], et)
    bf, bk = body["fields"], body["keywords"]
    q_body = interpolate_table(bf["ET"], np.c_[bf["J2000Q0"], bf["J2000Q1"], bf["J2000Q2"],
                                               bf["J2000Q3"]], et, kind="quaternion")
    const = _tuple(bk.get("ConstantFrames", []))
    if const and body_frame_code and int(const[0]) != body_frame_code:
        raise ValueError(f"BodyRotation constant frames {const} do not end in the body frame "
                         f"{body_frame_code}")
    vel = None
    if "J2000XV" in xf:
        vel = interpolate_table(xf["ET"], np.c_[xf["J2000XV"], xf["J2000YV"], xf["J2000ZV"]],
                                et)
    sun_pos = None
    if sun is not None:
        sf = sun["fields"]
        sun_pos = interpolate_table(sf["ET"], np.c_[sf["J2000X"], sf["J2000Y"], sf["J2000Z"]],
                                    et, max_extrapolation_s=600.0)
    return {"position_j2000_km": pos, "velocity_j2000_km_s": vel, "inst_from_j2000": inst,
            "pa_from_j2000": quat_to_matrix(q_body), "me_from_pa": _constant_rotation(bk),
            "sun_position_j2000_km": sun_pos, "table_et": float(np.ravel(pf["ET"])[0])}


def geometry_from_isd(isd: dict, *, label: dict | None = None) -> CubeGeometry:
    """The same geometry from a CSM ISD (ALE/``isd_generate`` JSON of an ISIS cube).

    Parameters
    ----------
    isd : dict
        Parsed ISD with ``instrument_pointing``, ``instrument_position``, ``body_rotation``,
        ``sun_position``, ``naif_keywords``, ``center_ephemeris_time``.
    label : dict, optional
        The cube's ISIS label (for its AlphaCube: ISDs of reduced cubes do not carry it).
    """
    def table(block, names):
        fields = {"ET": np.asarray(block["ephemeris_times"], dtype=float)}
        key = "quaternions" if "quaternions" in block else "positions"
        data = np.asarray(block[key], dtype=float)
        for i, n in enumerate(names):
            fields[n] = data[:, i]
        if key == "positions" and "velocities" in block:
            vel = np.asarray(block["velocities"], dtype=float)
            for i, n in enumerate(("J2000XV", "J2000YV", "J2000ZV")):
                fields[n] = vel[:, i]
        kw = {}
        if "constant_rotation" in block:
            kw["ConstantRotation"] = block["constant_rotation"]
            kw["ConstantFrames"] = block.get("constant_frames", [])
        return {"fields": fields, "keywords": kw}

    qn = ["J2000Q0", "J2000Q1", "J2000Q2", "J2000Q3"]
    xn = ["J2000X", "J2000Y", "J2000Z"]
    et = float(isd["center_ephemeris_time"])
    naif = isd["naif_keywords"]
    geo = _compose(et, table(isd["instrument_pointing"], qn),
                   table(isd["instrument_position"], xn), table(isd["body_rotation"], qn),
                   table(isd["sun_position"], xn) if "sun_position" in isd else None,
                   int(naif.get("BODY_FRAME_CODE", 0)))
    geo.pop("table_et")
    w, h = int(isd["image_samples"]), int(isd["image_lines"])
    if label is not None and "AlphaCube" in label.get("IsisCube", {}):
        alpha = dict(label["IsisCube"]["AlphaCube"])
    else:
        alpha = {"AlphaSamples": w, "AlphaLines": h, "AlphaStartingSample": 0.5,
                 "AlphaStartingLine": 0.5, "AlphaEndingSample": w + 0.5,
                 "AlphaEndingLine": h + 0.5, "BetaSamples": w, "BetaLines": h}
    time_utc = ""
    if label is not None:
        time_utc = isis_time_string(
            label.get("IsisCube", {}).get("Instrument", {}).get("StartTime", ""))
    return CubeGeometry(et=et, time_utc=time_utc, naif_keywords=dict(naif), alpha_cube=alpha,
                        width=w, height=h, source={"isd": True}, **geo)


def read_control_network(path: str | Path) -> list[dict]:
    """Read an ISIS PVL control network (``Object = ControlNetwork``).

    Returns
    -------
    list of dict
        One per point: ``{"id", "type", "adjusted_xyz_km" (3,) or None,
        "measures": [{"serial", "sample", "line", "ignore"}]}`` (ISIS 1-based pixels).
    """
    path = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PendingDeprecationWarning)
            import pvl

            net = pvl.load(str(path))["ControlNetwork"]
    except Exception as exc:
        raise InputError(path, f"cannot read the control network ({type(exc).__name__})") from None
    points = []
    for key, pt in net.items():
        if key != "ControlPoint":
            continue
        xyz = None
        if "AdjustedX" in pt:
            xyz = np.array([float(_value(pt[k])) for k in ("AdjustedX", "AdjustedY",
                                                             "AdjustedZ")]) / 1000.0
        measures = []
        for mk, m in pt.items():
            if mk != "ControlMeasure":
                continue
            measures.append({"serial": str(m["SerialNumber"]), "sample": float(m["Sample"]),
                             "line": float(m["Line"]),
                             "ignore": str(m.get("Ignore", "False")).lower() == "true"})
        points.append({"id": str(pt["PointId"]), "type": str(pt.get("PointType", "")),
                       "ignore": str(pt.get("Ignore", "False")).lower() == "true",
                       "adjusted_xyz_km": xyz, "measures": measures})
    return points


def _value(v):
    return v.value if hasattr(v, "value") else v


# --------------------------------------------------------------------------------------------
# Line-scan cubes (LRO NAC)
# --------------------------------------------------------------------------------------------

#: ISIS ``InstrumentId`` of the line-scan cameras :func:`read_linescan_camera` models.
LINESCAN_INSTRUMENTS = ("NACL", "NACR")

_POSITION_CACHES = {"linear": "linear", "hermitespline": "hermite", "lagrange": "lagrange",
                    "polyfunction": "polynomial"}


def instrument_id(label: dict) -> str:
    """The label's ``Instrument.InstrumentId``, upper case ('' when absent)."""
    return str(label.get("IsisCube", {}).get("Instrument", {}).get("InstrumentId", "")).upper()


def _naif_number(naif: dict, key: str, path, *, index: int | None = None,
                 default: float | None = None) -> float:
    if key not in naif:
        if default is not None:
            return default
        raise InputError(path, f"NaifKeywords has no {key} (run spiceinit)")
    v = naif[key]
    v = v[index] if index is not None else v
    try:
        return float(_value(v))
    except (TypeError, ValueError):
        raise InputError(path, f"NaifKeywords {key} is not a number: {v!r}") from None


def _position_cache(table: dict, path, name: str):
    from pipeline.geometry.linescan import PositionCache

    f, kw = table["fields"], table["keywords"]
    kind = _POSITION_CACHES.get(str(kw.get("CacheType", "Linear")).lower())
    if kind is None:
        raise InputError(path, f"table {name}: CacheType {kw.get('CacheType')!r} is not read "
                               f"(Linear, HermiteSpline, PolyFunction are)")
    try:
        if kind == "polynomial":
            rec = np.c_[f["J2000SVX"], f["J2000SVY"], f["J2000SVZ"]]
            base, scale, _degree = rec[-1]
            return PositionCache(et=[base], position_km=[[np.nan] * 3], kind=kind,
                                 coefficients=rec[:-1], base_time=base, time_scale=scale)
        vel = np.c_[f["J2000XV"], f["J2000YV"], f["J2000ZV"]] if "J2000XV" in f else None
        return PositionCache(et=f["ET"], position_km=np.c_[f["J2000X"], f["J2000Y"],
                                                            f["J2000Z"]],
                             velocity_km_s=vel, kind=kind)
    except (KeyError, ValueError) as exc:
        raise InputError(path, f"table {name}: {exc}") from None


def _rotation_cache(table: dict, path, name: str):
    from pipeline.geometry.linescan import RotationCache

    f, kw = table["fields"], table["keywords"]
    if "J2000Q0" not in f:
        raise InputError(path, f"table {name}: only quaternion tables are read (this one holds "
                               "polynomial angles)")
    return RotationCache(et=f["ET"], quaternions=np.c_[f["J2000Q0"], f["J2000Q1"],
                                                        f["J2000Q2"], f["J2000Q3"]],
                         constant=_constant_rotation(kw))


def _clock_et(naif: dict, sclk_code: int, count: str) -> float | None:
    """The ET ISIS cached for a clock count (``CLOCK_ET_<sclk>_<count>_COMPUTED``, hex)."""
    for key, value in naif.items():
        if key.startswith(f"CLOCK_ET_{sclk_code}_") and key.endswith("_COMPUTED") and \
                key[len(f"CLOCK_ET_{sclk_code}_"):-len("_COMPUTED")] == count:
            return float(np.frombuffer(bytes.fromhex(str(value)), dtype="<f8")[0])
    return None


def read_linescan_camera(path: str | Path):
    """The line-scan camera of an spiceinit-ed LRO NAC cube (ISIS's ``LroNarrowAngleCamera``).

    Time of the top edge of the full image's first line: the ``SpacecraftClockPrerollCount``
    (the ET ISIS cached for it in NaifKeywords, else ``PrerollTime`` as UTC) plus
    ``CONSTANT_TIME_OFFSET`` plus ``ADDITIONAL_PREROLL`` line times; line time
    ``LineExposureDuration (1 + MULTIPLI_LINE_ERROR) + ADDITIVE_LINE_ERROR``. Detector:
    ``FOCAL_LENGTH``, ``TRANSX``/``TRANSY``, ``BORESIGHT_SAMPLE``/``LINE``, ``OD_K`` (one-term
    distortion along the detector), ``SpatialSumming``, ``SampleFirstPixel``; the crop or
    reduction from the AlphaCube group.

    Returns
    -------
    pipeline.geometry.linescan.LineScanCamera

    Raises
    ------
    InputError
        Not an LRO NAC cube, missing keywords or tables.
    """
    from pipeline.geometry.linescan import LineScanCamera, LineScanDetector

    path = Path(path)
    label, cube, inst = _cube_label(path)
    if instrument_id(label) not in LINESCAN_INSTRUMENTS:
        raise InputError(path, f"instrument {inst.get('InstrumentId', '?')} is not a line-scan "
                               f"camera selenofix models ({', '.join(LINESCAN_INSTRUMENTS)})")
    naif = dict(_naif_keywords(label, path))
    ik = int(cube.get("Kernels", {}).get("NaifFrameCode", -85600))
    p = f"INS{ik}_"
    if "LineExposureDuration" not in inst:
        raise InputError(path, "label has no Instrument.LineExposureDuration")
    line_rate = float(_value(inst["LineExposureDuration"])) / 1000.0
    line_rate *= 1.0 + _naif_number(naif, p + "MULTIPLI_LINE_ERROR", path, default=0.0)
    line_rate += _naif_number(naif, p + "ADDITIVE_LINE_ERROR", path, default=0.0)
    sclk = ik // 1000
    count = str(inst.get("SpacecraftClockPrerollCount", "NULL")).strip()
    et0 = _clock_et(naif, sclk, count) if count.upper() != "NULL" else None
    if et0 is None:
        if "PrerollTime" not in inst:
            raise InputError(path, "label has neither a cached preroll clock ET nor PrerollTime")
        et0 = utc_to_et(isis_time_string(inst["PrerollTime"]))
    et0 += _naif_number(naif, p + "ADDITIONAL_PREROLL", path, default=0.0) * line_rate
    et0 += _naif_number(naif, p + "CONSTANT_TIME_OFFSET", path, default=0.0)
    od_k = _naif_number(naif, p + "OD_K", path, default=0.0)
    try:
        detector = LineScanDetector(
            focal_length_mm=_naif_number(naif, p + "FOCAL_LENGTH", path),
            transx=tuple(_naif_number(naif, p + "TRANSX", path, index=i) for i in range(3)),
            transy=tuple(_naif_number(naif, p + "TRANSY", path, index=i) for i in range(3)),
            boresight_sample=_naif_number(naif, p + "BORESIGHT_SAMPLE", path),
            boresight_line=_naif_number(naif, p + "BORESIGHT_LINE", path),
            sample_summing=float(inst.get("SpatialSumming", 1)),
            starting_sample=float(inst.get("SampleFirstPixel", 0)) + 1.0,
            z_direction=1.0, distortion="lro_nac", od_k=(od_k,))
    except ValueError as exc:
        raise InputError(path, f"NaifKeywords: {exc}") from None
    dims = cube["Core"]["Dimensions"]
    w, h = int(dims["Samples"]), int(dims["Lines"])
    alpha = (0.0, 1.0, 0.0, 1.0)
    if "AlphaCube" in cube:
        a = cube["AlphaCube"]
        su = (float(a["AlphaEndingSample"]) - float(a["AlphaStartingSample"])) / \
            float(a["BetaSamples"])
        sv = (float(a["AlphaEndingLine"]) - float(a["AlphaStartingLine"])) / \
            float(a["BetaLines"])
        alpha = (float(a["AlphaStartingSample"]) - 0.5, su,
                 float(a["AlphaStartingLine"]) - 0.5, sv)
    tables = {n: read_table(path, n, label=label)
              for n in ("InstrumentPointing", "InstrumentPosition", "BodyRotation")}
    try:
        sun_table = read_table(path, "SunPosition", label=label)
    except InputError:
        sun_table = None
    frame_code = int(_naif_number(naif, "BODY_FRAME_CODE", path, default=0))
    const = _tuple(tables["BodyRotation"]["keywords"].get("ConstantFrames", []))
    if const and frame_code and int(const[0]) != frame_code:
        raise InputError(path, f"BodyRotation constant frames {const} do not end in the body "
                               f"frame {frame_code}")
    craft = " ".join(str(inst.get("SpacecraftName", "")).split())
    return LineScanCamera(
        width=w, height=h, detector=detector, et_start=et0, line_rate_s=line_rate,
        position=_position_cache(tables["InstrumentPosition"], path, "InstrumentPosition"),
        pointing=_rotation_cache(tables["InstrumentPointing"], path, "InstrumentPointing"),
        body=_rotation_cache(tables["BodyRotation"], path, "BodyRotation"),
        sun=None if sun_table is None else _position_cache(sun_table, path, "SunPosition"),
        alpha=alpha, name=f"{craft} {instrument_id(label)}")


def read_pvl_file(path: str | Path) -> dict:
    """A detached ISIS PVL file (parameter files such as ``NAC_PHO_LROC_Empirical.0003.pvl``).

    ISIS also accepts ``EndObject``/``EndGroup`` for ``End_Object``/``End_Group``; the ``pvl``
    package does not, so those spellings are normalised first.

    Raises
    ------
    InputError
        Missing or unparsable file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    text = path.read_text(encoding="latin-1")
    text = re.sub(r"(?im)^(\s*)End(Object|Group)\b", r"\1End_\2", text)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PendingDeprecationWarning)
            import pvl

            return pvl.loads(text)
    except Exception as exc:  # pvl raises several parser exceptions
        raise InputError(path, f"cannot parse the PVL file ({type(exc).__name__})") from None


#: ISIS ``InstrumentId`` of the push-frame cameras :func:`read_pushframe_camera` models.
PUSHFRAME_INSTRUMENTS = ("WAC-VIS", "WAC-UV")


def read_pushframe_camera(path: str | Path):
    """The push-frame camera of an spiceinit-ed LRO WAC cube (ISIS's ``LroWideAngleCamera``).

    Framelet times: the ``SpacecraftClockStartCount`` ET (cached in NaifKeywords) plus half
    the ``ExposureDuration``, then ``InterframeDelay`` per framelet; VIS framelets of 14
    lines (UV: 16, summed 4). Each band from the cube's ``BandBin.Center``: its detector rows
    (``FILTER_OFFSET``), its filter code ``naif_ik - (7 + FILTER_BANDID)`` (UV: 14) with its
    own ``FOCAL_LENGTH``, ``BORESIGHT_SAMPLE``/``LINE`` (+1: ISIS's detector origin),
    ``TRANSX``/``TRANSY`` and three-term ``OD_K``; the first detector sample from
    ``INS<ik>_<mode>_SAMPLE_OFFSET``. Cubes whose framelets are flipped (``DataFlipped =
    Yes``) are refused.

    Returns
    -------
    pipeline.geometry.linescan.PushFrameCamera

    Raises
    ------
    InputError
        Not an LRO WAC cube, missing keywords or tables.
    """
    from pipeline.geometry.linescan import LineScanDetector, PushFrameBand, PushFrameCamera

    path = Path(path)
    label, cube, inst = _cube_label(path)
    iid = instrument_id(label)
    if iid not in PUSHFRAME_INSTRUMENTS:
        raise InputError(path, f"instrument {inst.get('InstrumentId', '?')} is not a push-frame "
                               f"camera selenofix models ({', '.join(PUSHFRAME_INSTRUMENTS)})")
    if str(inst.get("DataFlipped", "No")).strip().lower() == "yes":
        raise InputError(path, "WAC cubes with flipped framelets (DataFlipped = Yes) are not read")
    if "AlphaCube" in cube:
        raise InputError(path, "cropped or reduced WAC cubes (AlphaCube) are not read")
    naif = dict(_naif_keywords(label, path))
    kernels = cube.get("Kernels", {})
    ik = int(kernels.get("NaifIkCode", kernels.get("NaifFrameCode", -85621)))
    p = f"INS{ik}_"
    uv_mode = iid == "WAC-UV"
    summing, height, ik_base = (4.0, 16, 14) if uv_mode else (1.0, 14, 7)
    for key in ("SpacecraftClockStartCount", "ExposureDuration", "InterframeDelay"):
        if key not in inst:
            raise InputError(path, f"label has no Instrument.{key}")
    et0 = _clock_et(naif, ik // 1000, str(inst["SpacecraftClockStartCount"]).strip())
    if et0 is None:
        if "StartTime" not in inst:
            raise InputError(path, "label has neither a cached clock ET nor StartTime")
        et0 = utc_to_et(isis_time_string(inst["StartTime"]))
    et0 += float(_value(inst["ExposureDuration"])) / 1000.0 / 2.0
    rate = float(_value(inst["InterframeDelay"])) / 1000.0
    mode = str(inst.get("InstrumentModeId", "COLOR")).strip().upper()
    if mode == "BW":
        mode += str(inst.get("Mode", "")).strip()
    start_sample = _naif_number(naif, p + f"{mode}_SAMPLE_OFFSET", path) + 1.0
    centers = [int(float(c)) for c in _tuple(cube["BandBin"]["Center"])]
    fbc = [int(float(x)) for x in _tuple(naif.get(p + "FILTER_BANDCENTER", []))]
    foff = [int(float(x)) for x in _tuple(naif.get(p + "FILTER_OFFSET", []))]
    fid = [int(float(x)) for x in _tuple(naif.get(p + "FILTER_BANDID", []))]
    if not (fbc and len(fbc) == len(foff) == len(fid)):
        raise InputError(path, f"NaifKeywords lack {p}FILTER_BANDCENTER/OFFSET/BANDID")
    color_offset = int(inst.get("ColorOffset", 0))
    order = sorted(fbc, key=lambda c: foff[fbc.index(c)])  # filters by detector row
    bands = []
    for c in centers:
        if c not in fbc:
            raise InputError(path, f"band centre {c} nm is not one of the filters {fbc}")
        i = fbc.index(c)
        q = f"INS{ik - (ik_base + fid[i])}_"
        try:
            det = LineScanDetector(
                focal_length_mm=_naif_number(naif, q + "FOCAL_LENGTH", path),
                transx=tuple(_naif_number(naif, q + "TRANSX", path, index=j) for j in range(3)),
                transy=tuple(_naif_number(naif, q + "TRANSY", path, index=j) for j in range(3)),
                boresight_sample=_naif_number(naif, q + "BORESIGHT_SAMPLE", path) + 1.0,
                boresight_line=_naif_number(naif, q + "BORESIGHT_LINE", path) + 1.0,
                distortion="lro_wac",
                od_k=tuple(_naif_number(naif, q + "OD_K", path, index=j) for j in range(3)))
        except ValueError as exc:
            raise InputError(path, f"NaifKeywords {q}: {exc}") from None
        bands.append(PushFrameBand(detector=det, first_line=float(foff[i]),
                                   framelet_offset=order.index(c) * color_offset,
                                   name=f"{c} nm"))
    tables = {n: read_table(path, n, label=label)
              for n in ("InstrumentPointing", "InstrumentPosition", "BodyRotation")}
    try:
        sun_table = read_table(path, "SunPosition", label=label)
    except InputError:
        sun_table = None
    dims = cube["Core"]["Dimensions"]
    craft = " ".join(str(inst.get("SpacecraftName", "")).split())
    return PushFrameCamera(
        width=int(dims["Samples"]), height=int(dims["Lines"]), bands=tuple(bands),
        et_start=et0, framelet_rate_s=rate, framelet_height=height,
        position=_position_cache(tables["InstrumentPosition"], path, "InstrumentPosition"),
        pointing=_rotation_cache(tables["InstrumentPointing"], path, "InstrumentPointing"),
        body=_rotation_cache(tables["BodyRotation"], path, "BodyRotation"),
        sun=None if sun_table is None else _position_cache(sun_table, path, "SunPosition"),
        sample_summing=summing, line_summing=summing, starting_sample=start_sample,
        name=f"{craft} {iid}")
