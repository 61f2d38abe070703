"""SPICE kernels of a simulated lunar orbit, written with spiceypy, and the truth they hold.

The orbit, the Moon's rotation and the camera's pointing are closed-form functions of time
(:class:`SimulatedOrbit`); :func:`write_orbit_kernels` samples them into real kernel formats:
an SPK of type 13 (the spacecraft about the Moon, the Moon about the Sun, the Sun at the solar
system barycentre), two CKs of type 3 (the spacecraft's attitude and the Moon's principal
axes, both relative to J2000), an SCLK, an FK (the Moon's PA and ME frames, the NAIF way:
MOON_ME a TK frame relative to MOON_PA with the DE421 angles of ``moon_080317.tf``; the
spacecraft and its camera), an IK (focal length, pixel pitch, CCD size, boresight pixel and
FOV), an LSK with NAIF's leap seconds (``naif0012.tls``) and a metakernel of them all.
A test reads them back through :mod:`pipeline.io.spice` and compares with
:meth:`SimulatedOrbit.truth`, computed here without SPICE.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: NAIF ids of the simulated spacecraft, its frames and its camera.
SC_ID, SC_FRAME_ID, CAMERA_ID = -999, -999000, -999100
SC_NAME, SC_FRAME, CAMERA = "SIMSAT", "SIMSAT_SPACECRAFT", "SIMSAT_CAMERA"
MOON_PA_ID, MOON_ME_ID = 31000, 31001
GM_MOON_KM3_S2 = 4902.800066
AU_KM = 149_597_870.7
#: The camera's interior orientation as the IK states it (ISIS/NAIF pixel numbers: the first
#: pixel's centre is 1.0).
FOCAL_MM, PITCH_MM = 100.0, 0.010
SAMPLES, LINES = 1024, 768
BORESIGHT_SAMPLE, BORESIGHT_LINE = 520.25, 380.75
#: The instrument frame relative to the spacecraft frame: TK angles (deg) about (3, 2, 1).
CAMERA_ANGLES_DEG = (0.8, -0.5, 0.3)
#: MOON_ME relative to MOON_PA, arcsec about (3, 2, 1) (``moon_080317.tf``, DE421).
ME_ANGLES_ARCSEC = (67.92, 78.56, 0.30)

LSK_TEXT = r"""KPL/LSK

Leap seconds of NAIF's naif0012.tls (leap seconds to 2017-01-01).

\begindata

DELTET/DELTA_T_A       =   32.184
DELTET/K               =    1.657D-3
DELTET/EB              =    1.671D-2
DELTET/M               = (  6.239996D0   1.99096871D-7 )

DELTET/DELTA_AT        = ( 10,   @1972-JAN-1
                           11,   @1972-JUL-1
                           12,   @1973-JAN-1
                           13,   @1974-JAN-1
                           14,   @1975-JAN-1
                           15,   @1976-JAN-1
                           16,   @1977-JAN-1
                           17,   @1978-JAN-1
                           18,   @1979-JAN-1
                           19,   @1980-JAN-1
                           20,   @1981-JUL-1
                           21,   @1982-JUL-1
                           22,   @1983-JUL-1
                           23,   @1985-JUL-1
                           24,   @1988-JAN-1
                           25,   @1990-JAN-1
                           26,   @1991-JAN-1
                           27,   @1992-JUL-1
                           28,   @1993-JUL-1
                           29,   @1994-JUL-1
                           30,   @1996-JAN-1
                           31,   @1997-JUL-1
                           32,   @1999-JAN-1
                           33,   @2006-JAN-1
                           34,   @2009-JAN-1
                           35,   @2012-JUL-1
                           36,   @2015-JUL-1
                           37,   @2017-JAN-1 )

\begintext
"""


def rot(axis: int, angle_rad: float) -> np.ndarray:
    """SPICE's frame rotation ``[angle]_axis`` (rotates the frame by +angle)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    i, j = [(1, 2), (2, 0), (0, 1)][axis - 1]
    m = np.eye(3)
    m[i, i] = m[j, j] = c
    m[i, j], m[j, i] = s, -s
    return m


def tk_from_relative(angles_rad, axes=(3, 2, 1)) -> np.ndarray:
    """The rotation taking a vector's components in the relative frame to those in a TK
    frame defined by ANGLES/AXES: the TK matrix ``[a1][a2][a3]`` takes TK components to
    relative ones (frames.req), so this is its transpose."""
    m = np.eye(3)
    for axis, angle in zip(axes, angles_rad, strict=True):
        m = m @ rot(axis, angle)
    return m.T


@dataclass(frozen=True)
class SimulatedOrbit:
    """A circular polar-ish orbit about a uniformly rotating Moon, a nadir-looking camera.

    Times are TDB seconds past J2000 (SPICE's ET). All closed form, no SPICE.
    """

    et0: float = 8.2e8                 # 2025-12-25, TDB s past J2000
    duration_s: float = 1200.0
    step_s: float = 10.0
    altitude_km: float = 100.0
    inclination_deg: float = 80.0
    node_deg: float = 30.0
    u0_deg: float = 10.0
    moon_w0_deg: float = 123.0        # the Moon's prime meridian angle at et0
    moon_tilt_deg: float = 6.7        # its axis from J2000 +z
    sun_lon0_deg: float = 40.0
    radius_km: float = 1737.4

    @property
    def a_km(self) -> float:
        return self.radius_km + self.altitude_km

    @property
    def n_rad_s(self) -> float:
        return float(np.sqrt(GM_MOON_KM3_S2 / self.a_km**3))

    def _pq(self):
        i, node = np.radians(self.inclination_deg), np.radians(self.node_deg)
        p = np.array([np.cos(node), np.sin(node), 0.0])
        q = np.array([-np.sin(node) * np.cos(i), np.cos(node) * np.cos(i), np.sin(i)])
        return p, q

    def sc_state_j2000(self, et: float) -> np.ndarray:
        """Spacecraft relative to the Moon, J2000: (x, y, z, vx, vy, vz), km and km/s."""
        p, q = self._pq()
        u = np.radians(self.u0_deg) + self.n_rad_s * (et - self.et0)
        pos = self.a_km * (np.cos(u) * p + np.sin(u) * q)
        vel = self.a_km * self.n_rad_s * (-np.sin(u) * p + np.cos(u) * q)
        return np.concatenate([pos, vel])

    def sun_state_from_moon_j2000(self, et: float) -> np.ndarray:
        """The Sun relative to the Moon, J2000 (a circle of 1 AU in the J2000 x-y plane)."""
        w = 2 * np.pi / (365.25 * 86400.0)
        lam = np.radians(self.sun_lon0_deg) + w * (et - self.et0)
        pos = AU_KM * np.array([np.cos(lam), np.sin(lam), 0.0])
        vel = AU_KM * w * np.array([-np.sin(lam), np.cos(lam), 0.0])
        return np.concatenate([pos, vel])

    def pa_from_j2000(self, et: float) -> np.ndarray:
        """MOON_PA from J2000: the axis tilted about x, the prime meridian turning about z."""
        w = 2 * np.pi / (27.321661 * 86400.0)
        angle = np.radians(self.moon_w0_deg) + w * (et - self.et0)
        return rot(3, angle) @ rot(1, np.radians(self.moon_tilt_deg))

    def camera_from_j2000(self, et: float) -> np.ndarray:
        """The camera looks at the Moon's centre, image +y (down) along the flight."""
        s = self.sc_state_j2000(et)
        z = -s[:3] / np.linalg.norm(s[:3])
        y = s[3:] - (s[3:] @ z) * z
        y /= np.linalg.norm(y)
        return np.vstack([np.cross(y, z), y, z])

    def camera_from_sc(self) -> np.ndarray:
        return tk_from_relative(np.radians(CAMERA_ANGLES_DEG))

    def sc_from_j2000(self, et: float) -> np.ndarray:
        return self.camera_from_sc().T @ self.camera_from_j2000(et)

    def me_from_pa(self) -> np.ndarray:
        return tk_from_relative(np.radians(np.array(ME_ANGLES_ARCSEC) / 3600.0))

    def truth(self, et: float) -> dict:
        """The pose and the Sun at ``et`` in MOON_ME: what a sidecar must hold."""
        me = self.me_from_pa() @ self.pa_from_j2000(et)
        sun = me @ self.sun_state_from_moon_j2000(et)[:3]
        return {"position_km": me @ self.sc_state_j2000(et)[:3],
                "cam_from_world_rotation": self.camera_from_j2000(et) @ me.T,
                "sun_direction": sun / np.linalg.norm(sun),
                "fx": FOCAL_MM / PITCH_MM, "fy": FOCAL_MM / PITCH_MM,
                "cx": BORESIGHT_SAMPLE - 0.5, "cy": BORESIGHT_LINE - 0.5,
                "width": SAMPLES, "height": LINES}


def _fk_text() -> str:
    a = ME_ANGLES_ARCSEC
    c = CAMERA_ANGLES_DEG
    return rf"""KPL/FK

The simulated Moon (PA from a CK, ME a TK frame relative to it), spacecraft and camera.

\begindata

NAIF_BODY_NAME += ( '{SC_NAME}', '{CAMERA}' )
NAIF_BODY_CODE += ( {SC_ID}, {CAMERA_ID} )

FRAME_MOON_PA                  = {MOON_PA_ID}
FRAME_{MOON_PA_ID}_NAME        = 'MOON_PA'
FRAME_{MOON_PA_ID}_CLASS       = 3
FRAME_{MOON_PA_ID}_CLASS_ID    = {MOON_PA_ID}
FRAME_{MOON_PA_ID}_CENTER      = 301
CK_{MOON_PA_ID}_SCLK           = {SC_ID}
CK_{MOON_PA_ID}_SPK            = 301

FRAME_MOON_ME                  = {MOON_ME_ID}
FRAME_{MOON_ME_ID}_NAME        = 'MOON_ME'
FRAME_{MOON_ME_ID}_CLASS       = 4
FRAME_{MOON_ME_ID}_CLASS_ID    = {MOON_ME_ID}
FRAME_{MOON_ME_ID}_CENTER      = 301
TKFRAME_{MOON_ME_ID}_SPEC      = 'ANGLES'
TKFRAME_{MOON_ME_ID}_RELATIVE  = 'MOON_PA'
TKFRAME_{MOON_ME_ID}_ANGLES    = ( {a[0]} {a[1]} {a[2]} )
TKFRAME_{MOON_ME_ID}_AXES      = ( 3 2 1 )
TKFRAME_{MOON_ME_ID}_UNITS     = 'ARCSECONDS'

FRAME_{SC_FRAME}               = {SC_FRAME_ID}
FRAME_{SC_FRAME_ID}_NAME       = '{SC_FRAME}'
FRAME_{SC_FRAME_ID}_CLASS      = 3
FRAME_{SC_FRAME_ID}_CLASS_ID   = {SC_FRAME_ID}
FRAME_{SC_FRAME_ID}_CENTER     = {SC_ID}
CK_{SC_FRAME_ID}_SCLK          = {SC_ID}
CK_{SC_FRAME_ID}_SPK           = {SC_ID}

FRAME_{CAMERA}                 = {CAMERA_ID}
FRAME_{CAMERA_ID}_NAME         = '{CAMERA}'
FRAME_{CAMERA_ID}_CLASS        = 4
FRAME_{CAMERA_ID}_CLASS_ID     = {CAMERA_ID}
FRAME_{CAMERA_ID}_CENTER       = {SC_ID}
TKFRAME_{CAMERA_ID}_SPEC       = 'ANGLES'
TKFRAME_{CAMERA_ID}_RELATIVE   = '{SC_FRAME}'
TKFRAME_{CAMERA_ID}_ANGLES     = ( {c[0]} {c[1]} {c[2]} )
TKFRAME_{CAMERA_ID}_AXES       = ( 3 2 1 )
TKFRAME_{CAMERA_ID}_UNITS      = 'DEGREES'

\begintext
"""


def _ik_text() -> str:
    half_w = np.degrees(np.arctan(0.5 * SAMPLES * PITCH_MM / FOCAL_MM))
    half_h = np.degrees(np.arctan(0.5 * LINES * PITCH_MM / FOCAL_MM))
    i = CAMERA_ID
    return rf"""KPL/IK

The simulated frame camera.

\begindata

INS{i}_FOCAL_LENGTH       = {FOCAL_MM}
INS{i}_PIXEL_PITCH        = {PITCH_MM}
INS{i}_PIXEL_SAMPLES      = {SAMPLES}
INS{i}_PIXEL_LINES        = {LINES}
INS{i}_BORESIGHT_SAMPLE   = {BORESIGHT_SAMPLE}
INS{i}_BORESIGHT_LINE     = {BORESIGHT_LINE}
INS{i}_FOV_FRAME          = '{CAMERA}'
INS{i}_FOV_SHAPE          = 'RECTANGLE'
INS{i}_BORESIGHT          = ( 0.0 0.0 1.0 )
INS{i}_FOV_CLASS_SPEC     = 'ANGLES'
INS{i}_FOV_REF_VECTOR     = ( 1.0 0.0 0.0 )
INS{i}_FOV_REF_ANGLE      = {half_w:.9f}
INS{i}_FOV_CROSS_ANGLE    = {half_h:.9f}
INS{i}_FOV_ANGLE_UNITS    = 'DEGREES'

\begintext
"""


def _sclk_text(et_at_tick0: float) -> str:
    k = -SC_ID
    return rf"""KPL/SCLK

A clock of the simulated spacecraft: TDB seconds (2 fields, 65536 ticks a second).

\begindata

SCLK_KERNEL_ID            = ( @2025-01-01/00:00:00 )
SCLK_DATA_TYPE_{k}        = ( 1 )
SCLK01_TIME_SYSTEM_{k}    = ( 1 )
SCLK01_N_FIELDS_{k}       = ( 2 )
SCLK01_MODULI_{k}         = ( 4294967296 65536 )
SCLK01_OFFSETS_{k}        = ( 0 0 )
SCLK01_OUTPUT_DELIM_{k}   = ( 1 )
SCLK_PARTITION_START_{k}  = ( 0.0 )
SCLK_PARTITION_END_{k}    = ( 2.81474976710655E+14 )
SCLK01_COEFFICIENTS_{k}   = ( 0.0 {et_at_tick0:.1f} 1.0 )

\begintext
"""


def write_orbit_kernels(folder: Path, orbit: SimulatedOrbit | None = None) -> dict[str, Path]:
    """Write the kernels of ``orbit`` into ``folder``; return their paths by kind.

    Keys: ``lsk``, ``sclk``, ``fk``, ``ik``, ``spk``, ``ck``, ``moon_ck`` and ``metakernel``
    (a ``.tm`` that loads the others, with ``PATH_VALUES`` pointing at ``folder``).
    The kernel pool is cleared before and after.
    """
    import spiceypy as sp

    orbit = orbit or SimulatedOrbit()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {k: folder / n for k, n in (
        ("lsk", "naif0012.tls"), ("sclk", "simsat.tsc"), ("fk", "simsat.tf"),
        ("ik", "simsat_camera.ti"), ("spk", "simsat.bsp"), ("ck", "simsat.bc"),
        ("moon_ck", "moon_pa.bc"), ("metakernel", "simsat.tm"))}
    paths["lsk"].write_text(LSK_TEXT)
    paths["sclk"].write_text(_sclk_text(orbit.et0 - 1.0e6))
    paths["fk"].write_text(_fk_text())
    paths["ik"].write_text(_ik_text())
    epochs = orbit.et0 + np.arange(0.0, orbit.duration_s + 0.5 * orbit.step_s, orbit.step_s)
    sp.kclear()
    try:
        for k in ("lsk", "sclk", "fk", "ik"):
            sp.furnsh(str(paths[k]))
        for k in ("spk", "ck", "moon_ck"):
            paths[k].unlink(missing_ok=True)
        first, last = float(epochs[0]), float(epochs[-1])
        handle = sp.spkopn(str(paths["spk"]), "SIMSAT", 0)
        # the Sun's segments a day wider: light time from the Sun (499 s) reaches before et0
        sun_epochs = np.arange(first - 86400.0, last + 86400.0 + 1.0, 3600.0)
        sun_from_moon = np.array([orbit.sun_state_from_moon_j2000(t) for t in sun_epochs])
        segments = [(SC_ID, 301, np.array([orbit.sc_state_j2000(t) for t in epochs]), epochs),
                    (301, 10, -sun_from_moon, sun_epochs),
                    (10, 0, np.zeros((sun_epochs.size, 6)), sun_epochs)]
        for body, centre, states, times in segments:
            sp.spkw13(handle, body, centre, "J2000", float(times[0]), float(times[-1]),
                      f"SIM {body} WRT {centre}", 7, times.size, states.tolist(),
                      times.tolist())
        sp.spkcls(handle)
        ticks = [sp.sce2c(SC_ID, float(t)) for t in epochs]
        for key, frame_id, matrices in (
                ("ck", SC_FRAME_ID, [orbit.sc_from_j2000(t) for t in epochs]),
                ("moon_ck", MOON_PA_ID, [orbit.pa_from_j2000(t) for t in epochs])):
            handle = sp.ckopn(str(paths[key]), "SIM CK", 0)
            quats = np.array([sp.m2q(m) for m in matrices])
            sp.ckw03(handle, ticks[0], ticks[-1], frame_id, "J2000", False, f"SIM {frame_id}",
                     len(ticks), ticks, quats.tolist(), np.zeros((len(ticks), 3)).tolist(),
                     1, [ticks[0]])
            sp.ckcls(handle)
    finally:
        sp.kclear()
    names = [paths[k].name for k in ("lsk", "sclk", "fk", "ik", "spk", "ck", "moon_ck")]
    listing = "\n".join(f"                     '$KERNELS/{n}'" for n in names)
    paths["metakernel"].write_text(rf"""KPL/MK

The simulated orbit's kernels.

\begindata

PATH_VALUES     = ( '{folder.resolve()}' )
PATH_SYMBOLS    = ( 'KERNELS' )
KERNELS_TO_LOAD = (
{listing}
                  )

\begintext
""")
    return paths


def main(argv: list[str] | None = None) -> int:
    """``python -m tests.pipeline.io.spice_kernels DIR``: write the kernels into DIR, print
    the metakernel, the camera's name and a UTC time inside their coverage."""
    import sys

    import spiceypy as sp

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m tests.pipeline.io.spice_kernels DIR", file=sys.stderr)
        return 2
    orbit = SimulatedOrbit()
    paths = write_orbit_kernels(Path(args[0]), orbit)
    sp.furnsh(str(paths["lsk"]))
    try:
        utc = sp.et2utc(orbit.et0 + 0.5 * orbit.duration_s, "ISOC", 3) + "Z"
    finally:
        sp.kclear()
    print(f"{paths['metakernel']} {CAMERA} {utc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
