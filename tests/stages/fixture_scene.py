"""A synthetic image scene for the identify/resect stage tests: catalogue parquet, sidecar,
craters.csv of a 'detect' stage, a StageContext builder."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from pipeline.catalogue.catalogue import Catalogue
from pipeline.evaluate.synthetic_views import (
    perturb_pose,
    random_crater_field,
    synthetic_view,
    view_pose,
)
from pipeline.geometry.camera import FrameCamera, Pose
from pipeline.geometry.selenography import xyz_to_latlon
from pipeline.io.sidecar import load_sidecar
from pipeline.run.registry import load_settings
from pipeline.run.stage import StageContext

W = H = 1012


def make_scene(root: Path, *, seed: int = 0, position_sigma_km: float = 5.0,
               attitude_sigma_deg: float = 1.0, prior_offset_km=None, k1: float = -0.02,
               sigma_px: float = 1.0, n_spurious: int = 4) -> dict:
    """Write catalogue.parquet, IMG.json, IMG.png, detect/craters.csv under ``root``."""
    rng = np.random.default_rng(seed)
    xyz, d = random_crater_field(900, -20.0, 145.0, 500.0, d_min_km=4.0, rng=rng)
    lat, lon, h = xyz_to_latlon(xyz)
    cat = Catalogue.from_arrays(lat, lon, d, h_km=h)
    pq.write_table(cat.table, root / "catalogue.parquet")
    R, C = view_pose(-20.3, 145.4, 110.0, yaw_deg=25.0, tilt_deg=(1.5, -1.0))
    cam = FrameCamera(width=W, height=H, fx=672.2, fy=672.2, cx=W / 2, cy=H / 2, k1=k1)
    v = synthetic_view(cat.xyz_km, d, R, C, cam.K, width=W, height=H, sigma_px=sigma_px,
                       n_spurious=n_spurious, rng=rng)
    # detections in raw (distorted) pixels: distort the ideal positions
    xy = (v.uv - cam.K[:2, 2]) / 672.2
    raw = cam.distort(xy) * 672.2 + cam.K[:2, 2]
    det = root / "detect"
    det.mkdir(exist_ok=True)
    with open(det / "craters.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["u_px", "v_px", "a_px", "b_px", "angle_deg", "diameter_px", "diameter_km",
                    "confidence"])
        for (u, vv), dp in zip(raw, v.diameter_px, strict=False):
            w.writerow([u, vv, dp / 2, dp / 2, 0.0, dp, dp * 0.16, 0.9])
    Rp, Cp = perturb_pose(R, C, position_sigma_km=position_sigma_km,
                          attitude_sigma_deg=attitude_sigma_deg, rng=rng)
    if prior_offset_km is not None:
        Cp = C + np.asarray(prior_offset_km, float)
    side = {"schema": "selenofix.image/1", "image_id": "SYN-1",
            "time_utc": "1971-07-31T01:25:02.243Z",
            "camera": {"model": "pinhole", "width": W, "height": H, "fx": 672.2, "fy": 672.2,
                       "cx": W / 2, "cy": H / 2,
                       "distortion": {"model": "opencv", "k1": k1, "k2": 0.0, "k3": 0.0,
                                      "p1": 0.0, "p2": 0.0}},
            "prior": {"frame": "MOON_ME", "position_km": Cp.tolist(),
                      "position_sigma_km": position_sigma_km,
                      "cam_from_world_rotation": Rp.tolist(),
                      "attitude_sigma_deg": attitude_sigma_deg},
            "sun": {"frame": "MOON_ME", "direction": [1.0, 0.0, 0.0]}}
    (root / "IMG.json").write_text(json.dumps(side))
    from pipeline.io.imageio import write_png

    write_png(root / "IMG.png", np.full((H, W), 90, np.uint8))
    return {"R": R, "C": C, "truth": v.truth, "cat": cat, "pose": Pose(R, -R @ C)}


def context(root: Path, stage_cls, name: str, **overrides) -> StageContext:
    """A StageContext for ``stage_cls`` over the scene under ``root``."""
    settings = load_settings()
    cfg = stage_cls.Config(**overrides)
    out = root / "OUT" / "SYN-1" / f"0x_{name}" / ".tmp-test"
    out.mkdir(parents=True, exist_ok=True)
    inputs = {"detect": root / "detect"}
    if (root / "identify").is_dir():
        inputs["identify"] = root / "identify"
    return StageContext(image_id="SYN-1", image_path=root / "IMG.png",
                        meta_path=root / "IMG.json", sidecar=load_sidecar(root / "IMG.json"),
                        config=cfg, settings=settings, inputs=inputs, out=out,
                        resources={"catalogue": root / "catalogue.parquet",
                                   "image": root / "IMG.png", "meta": root / "IMG.json"})
