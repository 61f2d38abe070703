"""A control of the WAC registration: a rendered frame of known pose registered like a real one.

For AS15-M-0297 the simulator renders the frame through its own camera model (the 506 px grid
of ``bench/bench_real_reference.py``) at the WAC-reference pose, under the frame's Sun, with
the catalogue's craters at their catalogue positions; ``--albedo`` chooses the simulator's
albedo (``clementine``: an independent mosaic; ``wac_full``: the WAC mosaic itself, whose
pattern the drape shares). The render is then registered to the WAC drape from the SPICE
pose exactly as the real frame is (two passes, each pass band of the benchmark), and the
registered pose is compared with the pose it was rendered at, in the orbit's axes
(along-track: the SPICE baseline 0297 -> 0298 made horizontal). docs/real-frames.md has the
result. About 30 s per albedo.

    python scripts/reference_render_control.py [--albedo clementine wac_full] [--image ID]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_real_reference import BANDS, MARGIN_PX, N_PX, compare  # noqa: E402
from bench_real_reference import sample_pose as pose_of  # noqa: E402

from pipeline.core.config import DEFAULT_DEM  # noqa: E402
from pipeline.evaluate.mosaic_registration import pose_from_mosaic, render_mosaic_drape  # noqa: E402
from pipeline.geometry.apollo_metric import AlphaCube  # noqa: E402
from pipeline.geometry.camera import camera_from_sidecar  # noqa: E402
from pipeline.geometry.dem import open_dem  # noqa: E402
from pipeline.geometry.selenography import xyz_to_latlon  # noqa: E402
from pipeline.simulate import simulate as sim  # noqa: E402


def control(iid: str, albedo: str, dem) -> list[dict]:
    """Registered minus rendered pose, per pass band."""
    side = json.loads((REPO / "sample_images" / f"{iid}.json").read_text())
    cam = camera_from_sidecar(side["camera"]).for_rendering(AlphaCube.full_frame(N_PX, N_PX))
    sun = np.array(side["sun"]["direction"])
    ref, spice = pose_of(iid, "wac_reference"), pose_of(iid, "truth")
    base = pose_of("AS15-M-0298", "truth").center_km - pose_of("AS15-M-0297", "truth").center_km
    up = ref.center_km / np.linalg.norm(ref.center_km)
    along = base - (base @ up) * up
    along /= np.linalg.norm(along)
    axes = np.array([along, np.cross(up, along), up])
    lat, lon, h = xyz_to_latlon(ref.center_km[None])
    cfg = sim.SimConfig(width=N_PX, height=N_PX, albedo=albedo)
    img = sim.render_scene(sim.Scene(float(lat[0]), float(lon[0]), float(h[0]), seed=7,
                                     image_id=iid), cfg, camera=cam, pose=ref,
                           sun=sun).image.astype(np.float32)
    mask = np.zeros(img.shape, bool)
    mask[MARGIN_PX:-MARGIN_PX, MARGIN_PX:-MARGIN_PX] = True
    ren0 = render_mosaic_drape(cam, spice, sun, mosaic="wac_full")
    rows = []
    for band in BANDS:
        first = pose_from_mosaic(img, cam, spice, ren0, dem, band_px=band, mask=mask)
        ren1 = render_mosaic_drape(cam, first.pose, sun, mosaic="wac_full")
        second = pose_from_mosaic(img, cam, first.pose, ren1, dem, band_px=band, mask=mask)
        c = compare(second.pose.R, second.pose.center_km, ref.R, ref.center_km)
        c.update(albedo=albedo, band_px=list(band), ecc=second.ecc,
                 along_cross_radial_km=np.round(axes @ (second.pose.center_km
                                                        - ref.center_km), 3).tolist())
        rows.append(c)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--image", default="AS15-M-0297")
    ap.add_argument("--albedo", nargs="+", default=["clementine", "wac_full"])
    a = ap.parse_args(argv)
    dem = open_dem(DEFAULT_DEM)
    for albedo in a.albedo:
        for r in control(a.image, albedo, dem):
            print(f"{a.image} albedo {albedo:10s} band {r['band_px']}: registered - rendered "
                  f"along/cross/radial {r['along_cross_radial_km']} km, "
                  f"{r['attitude_deg']:.3f} deg, ECC {r['ecc']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
