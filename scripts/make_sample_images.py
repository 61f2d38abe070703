"""Regenerate ``sample_images/`` and ``data/isis/`` from the shared Apollo 15 Metric data.

* copies the full-frame PNGs AS15-M-0295..0298 (1012 x 1012, the whole scan resampled) as
  ``sample_images/AS15-M-029N.png``;
* reads the two spiceinit-ed crop cubes from ``data/isis/`` (``scripts/derive_isis_data.py``);
* 0297 and 0298: ``selenofix import-isis CUBE --image PNG`` with the prior perturbed by
  ``PERTURB_KM`` / ``PERTURB_DEG`` (fixed seeds) and the SPICE pose in ``*.truth.json``;
* 0295 and 0296 (no cubes): the prior is extrapolated from 0297 backwards in time (two-body
  orbit from the InstrumentPosition state, camera attitude held fixed in the local orbital
  frame, Moon rotation extrapolated from the 0297 and 0298 BodyRotation tables), with the
  frame interval of 0297 -> 0298. The same extrapolation 0297 -> 0298 is checked against
  0298's SPICE pose and the error is printed (and written into the sidecar's ``source``).
  The extrapolated pose is also written as the frame's ``*.truth.json`` (its SPICE-derived
  reference, with that ``pose_source``); their priors are that pose unperturbed.

Usage: ``python scripts/make_sample_images.py [--shared ../shared/data]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.cli.commands import import_isis  # noqa: E402
from pipeline.geometry.camera import Pose  # noqa: E402
from pipeline.io.isis import read_cube_geometry  # noqa: E402
from pipeline.io.sidecar import write_json_atomic, write_sidecar  # noqa: E402

GM_MOON_KM3_S2 = 4902.800066  # DE421
PERTURB = {"AS15-M-0297": (3.0, 0.3, 297), "AS15-M-0298": (4.0, 0.25, 298)}
EXTRAPOLATED = {"AS15-M-0296": 1, "AS15-M-0295": 2}  # frames before 0297


def two_body(r0, v0, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Propagate a state (km, km/s) by ``dt_s`` seconds in the Moon's point-mass field."""
    def f(_t, y):
        r = y[:3]
        return np.r_[y[3:], -GM_MOON_KM3_S2 * r / np.linalg.norm(r) ** 3]

    sol = solve_ivp(f, (0.0, dt_s), np.r_[r0, v0], rtol=1e-12, atol=1e-9, method="DOP853")
    return sol.y[:3, -1], sol.y[3:, -1]


def lvlh(r, v) -> np.ndarray:
    """Rows: radial, along-track, orbit normal (J2000 -> local orbital frame)."""
    er = r / np.linalg.norm(r)
    eh = np.cross(r, v)
    eh /= np.linalg.norm(eh)
    return np.array([er, np.cross(eh, er), eh])


def extrapolate(g0, g1, dt_s: float):
    """Pose (ME) and Sun direction at ``g0.et + dt_s`` from the state of ``g0``.

    ``g1`` (a later frame) gives the Moon's rotation rate (BodyRotation of both frames).
    """
    from pipeline.geometry.apollo_metric import CAM_FROM_ISIS_INSTRUMENT

    r, v = two_body(g0.position_j2000_km, g0.velocity_j2000_km_s, dt_s)
    cam_from_j2000 = CAM_FROM_ISIS_INSTRUMENT @ g0.inst_from_j2000
    cam_from_lvlh = cam_from_j2000 @ lvlh(g0.position_j2000_km, g0.velocity_j2000_km_s).T
    cam_from_j2000_t = cam_from_lvlh @ lvlh(r, v)
    r0 = Rotation.from_matrix(g0.pa_from_j2000)
    rel = Rotation.from_matrix(g1.pa_from_j2000) * r0.inv()
    w = dt_s / (g1.et - g0.et)
    pa_from_j2000 = (Rotation.from_rotvec(rel.as_rotvec() * w) * r0).as_matrix()
    me_from_j2000 = g0.me_from_pa @ pa_from_j2000
    pose = Pose.from_center(cam_from_j2000_t @ me_from_j2000.T, me_from_j2000 @ r)
    sun = me_from_j2000 @ g0.sun_position_j2000_km
    return pose, sun / np.linalg.norm(sun)


def pose_error(a: Pose, b: Pose) -> tuple[float, float]:
    """(position difference km, rotation angle deg) between two poses."""
    dR = a.R @ b.R.T
    ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(a.center_km - b.center_km)), float(ang)


def et_to_utc(et: float, ref_et: float, ref_utc: str) -> str:
    """UTC string at ``et``, from a reference epoch (no leap second between them)."""
    from datetime import datetime, timedelta

    t = datetime.fromisoformat(ref_utc.rstrip("Z")) + timedelta(seconds=et - ref_et)
    return t.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=REPO / ".." / "shared" / "data")
    args = ap.parse_args(argv)
    src = args.shared.resolve() / "images" / "apollo15_metric"
    out = REPO / "sample_images"
    isis_dir = REPO / "data" / "isis"
    out.mkdir(exist_ok=True)
    if not (isis_dir / "AS15-M-0297_crop.cub").is_file():
        raise SystemExit("data/isis/ is missing: run scripts/derive_isis_data.py first")
    for n in (295, 296, 297, 298):
        shutil.copyfile(src / f"AS15-M-0{n}_SML.png", out / f"AS15-M-0{n}.png")

    for image_id, (km, deg, seed) in PERTURB.items():
        cube = isis_dir / f"{image_id}_crop.cub"
        ns = argparse.Namespace(cube=cube, image=out / f"{image_id}.png", image_id=image_id,
                                out=out / f"{image_id}.json", position_sigma_km=5.0,
                                attitude_sigma_deg=0.6, perturb_km=km, perturb_deg=deg,
                                seed=seed, truth=out / f"{image_id}.truth.json")
        import_isis.main(ns)

    g7 = read_cube_geometry(isis_dir / "AS15-M-0297_crop.cub")
    g8 = read_cube_geometry(isis_dir / "AS15-M-0298_crop.cub")
    interval = g8.et - g7.et
    check_pose, _ = extrapolate(g7, g8, interval)
    dpos, dang = pose_error(check_pose, g8.pose)
    print(f"extrapolation check 0297 -> 0298 ({interval:.3f} s): {dpos * 1000:.1f} m, "
          f"{dang:.4f} deg")
    camera = g7.camera(width=1012, height=1012)
    for image_id, k in EXTRAPOLATED.items():
        dt = -k * interval
        pose, sun = extrapolate(g7, g8, dt)
        from types import SimpleNamespace

        geo = SimpleNamespace(pose=pose, sun_direction_me=sun,
                              time_utc=et_to_utc(g7.et + dt, g7.et, g7.time_utc))
        source = {"image": f"{image_id}.png", "rendering": "full scan resampled uniformly",
                  "alpha_cube": camera.source["alpha_cube"],
                  "pose_source": f"two-body extrapolation of AS15-M-0297 by {dt:.3f} s "
                                 "(attitude fixed in the local orbital frame); exposure time "
                                 "assumed one frame interval (0297 -> 0298) per frame",
                  "extrapolation_check_0297_to_0298": {"position_m": dpos * 1000,
                                                       "attitude_deg": dang}}
        doc = import_isis.build_sidecar(geo, camera=camera, image_id=image_id, pose=pose,
                                        position_sigma_km=5.0, attitude_sigma_deg=1.0,
                                        extra={"source": source})
        write_sidecar(out / f"{image_id}.json", doc)
        # the same pose as the frame's SPICE-derived reference (no SPICE table of its own)
        write_json_atomic(out / f"{image_id}.truth.json",
                          {"schema": "selenofix.truth/1", "image_id": image_id,
                           "frame": "MOON_ME", **pose.to_dict(), "source": source})
        print(out / f"{image_id}.json")
    for f in out.glob("AS15-M-*.json"):
        f.chmod(0o644)
    print(json.dumps({"interval_s": interval}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
