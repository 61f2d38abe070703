"""Render the example images of docs/simulator.md into docs/img/ (small PNGs).

    python scripts/make_simulator_figures.py

Low sun, high sun and oblique views of the synthetic surface (LOLA + catalogue craters +
hidden craters + roughness, Clementine albedo, lunar-Lambert), a real-texture view (the WAC
mosaic draped on LOLA at about 2 km/px) and the Apollo 15 AS15-M-0297 pose rendered both ways
beside the real frame (needs sample_images/AS15-M-0297.json and .truth.json). Reproducible:
fixed seeds. The WAC drape uses ../shared/data/mosaics/wac_global.jpg when present, else the
half-resolution copy in data/albedo/.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.geometry.camera import Pose, camera_from_sidecar  # noqa: E402
from pipeline.io.imageio import read_image, write_png  # noqa: E402
from pipeline.simulate import simulate as sim  # noqa: E402

OUT = REPO / "docs" / "img"


def small(img: np.ndarray, size: int) -> np.ndarray:
    img = np.asarray(img, dtype=np.float32)
    lo, hi = np.percentile(img, [0.5, 99.8])
    img = np.clip((img - lo) / max(hi - lo, 1e-6) * 255.0, 0, 255)
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA).astype(np.uint8)


def draw_truth(img: np.ndarray, r: sim.Rendering, scale: float) -> np.ndarray:
    rgb = np.repeat(img[..., None], 3, axis=2).copy()
    for c in r.craters:
        if not c["visible"]:
            continue
        centre = (int(round(c["ellipse_u_px"] * scale * 16)), int(round(c["ellipse_v_px"] * scale
                                                                          * 16)))
        axes = (int(round(c["a_px"] * scale * 16)), int(round(c["b_px"] * scale * 16)))
        cv2.ellipse(rgb, centre, axes, c["angle_deg"], 0, 360, (255, 200, 0), 1, cv2.LINE_AA,
                    shift=4)
    return rgb


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    cfg = sim.SimConfig(width=800, height=800, fov_deg=50.0)
    views = {
        "sim_low_sun": sim.Scene(lat_deg=-22.0, lon_deg=15.5, alt_km=80.0, sun_elevation_deg=8.0,
                                 sun_azimuth_deg=95.0, seed=1),
        "sim_high_sun": sim.Scene(lat_deg=-22.0, lon_deg=15.5, alt_km=80.0,
                                  sun_elevation_deg=60.0, sun_azimuth_deg=95.0, seed=1),
        "sim_oblique": sim.Scene(lat_deg=27.0, lon_deg=-12.0, alt_km=90.0, off_nadir_deg=45.0,
                                 look_azimuth_deg=10.0, sun_elevation_deg=15.0,
                                 sun_azimuth_deg=80.0, seed=3),
    }
    for name, scene in views.items():
        r = sim.render_scene(scene, cfg)
        write_png(OUT / f"{name}.png", small(r.image, 400))
        if name == "sim_low_sun":
            write_png(OUT / f"{name}_truth.png", draw_truth(small(r.image, 400), r, 0.5))
        print(name, r.timings_s)
    real = sim.SimConfig(width=800, height=800, fov_deg=40.0, shading="mosaic", albedo="wac_full",
                         albedo_scale=1.0, albedo_offset=0.0, catalogue_craters=False,
                         distractors=False, roughness_rms_slope_deg=0.0,
                         truth_sources=("head2010",), truth_min_diameter_px=8.0,
                         psf_sigma_px=0.5)
    r = sim.render_scene(sim.Scene(lat_deg=-5.0, lon_deg=-5.0, alt_km=2200.0,
                                   off_nadir_deg=10.0, look_azimuth_deg=200.0, seed=4), real)
    write_png(OUT / "sim_wac_drape.png", draw_truth(small(r.image, 400), r, 0.5))
    print("wac drape", r.truth["gsd_km"], sum(c["visible"] for c in r.craters))

    side_path = REPO / "sample_images" / "AS15-M-0297.json"
    truth_path = REPO / "sample_images" / "AS15-M-0297.truth.json"
    if side_path.exists() and truth_path.exists():
        side = json.loads(side_path.read_text())
        truth = json.loads(truth_path.read_text())
        cam = camera_from_sidecar(side["camera"], path=side_path)
        pose = Pose.from_center(np.array(truth["cam_from_world_rotation"]),
                                np.array(truth["position_km"]))
        sun = np.array(side["sun"]["direction"])
        scene = sim.Scene(lat_deg=0.0, lon_deg=0.0, alt_km=1.0, seed=297,
                          image_id="AS15-M-0297-sim")
        drape = sim.render_scene(scene, real, camera=cam, pose=pose, sun=sun)
        model = sim.render_scene(scene, sim.SimConfig(distractor_n1_per_km2=0.03), camera=cam,
                                 pose=pose, sun=sun)
        frame, _ = read_image(REPO / "sample_images" / "AS15-M-0297.png")
        gap = np.full((300, 6), 255, np.uint8)
        row = np.concatenate([small(frame, 300), gap, small(drape.image, 300), gap,
                              small(model.image, 300)], axis=1)
        write_png(OUT / "apollo15_0297_real_vs_sim.png", row)
        print("apollo", model.timings_s)


if __name__ == "__main__":
    main()
