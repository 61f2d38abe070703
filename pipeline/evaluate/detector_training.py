"""Training of the learned crater detector (:mod:`pipeline.detect.learned`) from scratch.

Data, all generated here with exact truth:

* **simulated frames** (:mod:`pipeline.simulate.simulate`, ``shading: model``): LOLA +
  catalogue and hidden craters + roughness, Sun incidence 30-85 deg at any azimuth, GSD
  40-400 m/px (craters of 8-300 px and more over the pyramid), mid latitudes and the poles,
  degraded rims (``rim_softening`` 0.02-0.10), sensor noise and blur; labels: the visible
  catalogue craters and the hidden (uncatalogued) craters the simulator drew;
* **real appearance**: views of the LROC WAC mosaic draped on LOLA (``shading: mosaic``,
  1.4-3.5 km/px), labelled with the Head et al. 2010 craters (D >= 20 km) and the LROC
  5-20 km craters, each where its rim is in view and at least 8 px across (smaller ones are
  *ignored*: neither crater nor background).

The rules that keep the evaluation honest are code (:func:`check_view_allowed`, asserted on
every view used for training or tuning, on the view's whole footprint): no such view holds a
pixel between 100 W and 10 E (:data:`FORBIDDEN_BOXES`), nor in 130-160 E x 35-5 S (around
the Apollo 15 strip), nor in the WAC validation region (:data:`VALIDATION_BOX`); the tuning
views lie in :data:`TUNING_BOX`. The real Apollo frames are never read here.

Targets per pyramid level ``k`` (the view reduced by ``2**k``): a Gaussian of sigma
``max(0.8, 0.08 r)`` px at each crater of diameter 8-40 px at that level
(:data:`pipeline.detect.learned.BAND_PX`) and its log radius around the centre; craters of
6-8 and 40-64 px are ignored near their centre (the neighbouring level finds them).

Loss: a quality focal loss on the heatmap (BCE x ``|y - p|^2``, by the number of craters)
plus the L1 error of the log radius near the centres. Augmentations per crop: rotations by
90 deg and flips, gamma 0.6-1.6, Gaussian noise, blur.

torch is imported only by the functions that need it (the ``train`` extra).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.detect.learned import ALIGN_PX, BAND_PX, normalise_image, reduce_level

__all__ = ["FORBIDDEN_BOXES", "VALIDATION_BOX", "TUNING_BOX", "TRAIN_LON_RANGES",
           "TrainConfig", "view_footprint", "check_view_allowed", "assert_view_allowed",
           "sample_view", "render_view", "level_targets", "build_dataset", "Batcher",
           "build_unet", "exported_module", "train", "export_onnx", "tune_threshold",
           "learning_curve_figure"]

REPO = Path(__file__).resolve().parents[2]
#: (lon_min, lon_max, lat_min, lat_max), deg east: no training or tuning pixel inside
FORBIDDEN_BOXES = ((-100.0, 10.0, -90.0, 90.0),      # the near side's west: sample frames, ...
                   (130.0, 160.0, -35.0, -5.0))     # around the Apollo 15 strip
#: the WAC validation region (benchmark only) and the tuning region (threshold, curve)
VALIDATION_BOX = (-165.0, -125.0, -50.0, -5.0)
TUNING_BOX = (-165.0, -125.0, 5.0, 50.0)
#: longitude ranges the training views' centres are drawn from (deg east)
TRAIN_LON_RANGES = ((20.0, 120.0), (165.0, 180.0), (-180.0, -172.0))
#: the simulator's configuration of the WAC drape (as configs/suites.yaml real_texture)
WAC_SIM = dict(shading="mosaic", albedo="wac_full", albedo_scale=1.0, albedo_offset=0.0,
               catalogue_craters=False, distractors=False, roughness_rms_slope_deg=0.0,
               truth_sources=("head2010", "lroc"), truth_min_diameter_px=4.0,
               psf_sigma_px=0.5, max_cells_per_pixel=4.0)
#: diameters (px, at one level) ignored near their centre: the edges of the band
IGNORE_PX = ((6.0, BAND_PX[0]), (BAND_PX[1], 64.0))
#: the smallest labelled real-appearance crater (px at the view's resolution)
WAC_MIN_LABEL_PX = 8.0


@dataclass(frozen=True)
class TrainConfig:
    """What ``make train-detector`` trains (every number that changes the weights)."""

    seed: int = 25
    n_sim: int = 48
    n_wac: int = 96
    n_tune_sim: int = 6
    n_tune_wac: int = 12
    sim_px: int = 512
    wac_px: int = 384
    crop_px: int = 128
    batch: int = 16
    steps: int = 2000
    lr: float = 3e-3
    weight_decay: float = 1e-4
    channels: tuple = (8, 16, 32, 64)
    eval_every: int = 100
    threads: int = 1


# ----------------------------------------------------------------------------- the rules
def _in_box(lat, lon, box) -> np.ndarray:
    lo0, lo1, la0, la1 = box
    return (lon >= lo0) & (lon <= lo1) & (lat >= la0) & (lat <= la1)


def view_footprint(camera, pose, *, step_px: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Latitudes and longitudes of the ground under a grid of pixels (and the image edges).

    Parameters
    ----------
    camera : camera object
    pose : pipeline.geometry.camera.Pose
    step_px : int, optional

    Returns
    -------
    lat_deg, lon_deg : ndarray, shape (N,)
        Of the pixels whose ray meets the sphere.
    """
    from pipeline.geometry.camera import intersect_sphere, rays_world
    from pipeline.geometry.selenography import xyz_to_latlon

    w, h = camera.width, camera.height
    us = np.unique(np.r_[np.arange(0.0, w, step_px), w])
    vs = np.unique(np.r_[np.arange(0.0, h, step_px), h])
    uu, vv = np.meshgrid(us, vs)
    o, d = rays_world(camera, pose, np.c_[uu.ravel(), vv.ravel()])
    X = intersect_sphere(o, d)
    X = X[np.all(np.isfinite(X), axis=1)]
    lat, lon, _ = xyz_to_latlon(X)
    return np.asarray(lat, float), np.asarray(lon, float)


def check_view_allowed(lat_deg, lon_deg, *, role: str) -> str | None:
    """Why a view may not be used for ``role``, or None when it may.

    Parameters
    ----------
    lat_deg, lon_deg : array_like, shape (N,)
        The view's footprint (:func:`view_footprint`).
    role : {"train", "tune", "validate"}
        Training and tuning views avoid :data:`FORBIDDEN_BOXES`; training views also the
        validation and tuning boxes, tuning views the validation box; validation views lie in
        :data:`VALIDATION_BOX` and avoid the forbidden boxes.

    Returns
    -------
    str or None
    """
    lat = np.asarray(lat_deg, float)
    lon = (np.asarray(lon_deg, float) + 180.0) % 360.0 - 180.0
    if lat.size == 0:
        return "the view does not see the Moon"
    for box in FORBIDDEN_BOXES:
        if np.any(_in_box(lat, lon, box)):
            return f"footprint enters the held-out box {box}"
    if role == "train":
        for box in (VALIDATION_BOX, TUNING_BOX):
            if np.any(_in_box(lat, lon, box)):
                return f"footprint enters the validation/tuning box {box}"
    elif role == "tune":
        if np.any(_in_box(lat, lon, VALIDATION_BOX)):
            return f"footprint enters the validation box {VALIDATION_BOX}"
        if not np.all(_in_box(lat, lon, TUNING_BOX)):
            return f"footprint leaves the tuning box {TUNING_BOX}"
    elif role == "validate":
        if not np.all(_in_box(lat, lon, VALIDATION_BOX)):
            return f"footprint leaves the validation box {VALIDATION_BOX}"
    else:
        raise ValueError(f"role must be train, tune or validate, got {role!r}")
    return None


def assert_view_allowed(camera, pose, *, role: str) -> None:
    """Raise AssertionError when a view breaks the rules of :func:`check_view_allowed`."""
    lat, lon = view_footprint(camera, pose)
    why = check_view_allowed(lat, lon, role=role)
    assert why is None, f"view not allowed for {role}: {why}"


# ----------------------------------------------------------------------------- views
def _draw_lon(rng, ranges) -> float:
    widths = np.array([b - a for a, b in ranges])
    i = rng.choice(len(ranges), p=widths / widths.sum())
    return float(rng.uniform(*ranges[i]))


def sample_view(kind: str, role: str, index: int, *, seed: int, size_px: int,
                max_tries: int = 200):
    """A random allowed view: the simulator's scene and configuration.

    Parameters
    ----------
    kind : {"sim", "wac"}
    role : {"train", "tune", "validate"}
    index : int
        View number; the draw is ``default_rng([seed, kind, role, index])``.
    seed : int
    size_px : int
        Side of the square view, px.
    max_tries : int, optional
        Draws until the footprint is allowed.

    Returns
    -------
    scene : pipeline.simulate.simulate.Scene
    cfg : pipeline.simulate.simulate.SimConfig
    """
    from pipeline.simulate import simulate as sim

    kid = {"sim": 1, "wac": 2}[kind]
    rid = {"train": 1, "tune": 2, "validate": 3}[role]
    rng = np.random.default_rng([seed, kid, rid, index])
    for _ in range(max_tries):
        if role == "train":
            lon = _draw_lon(rng, TRAIN_LON_RANGES)
            polar = kind == "sim" and rng.random() < 0.15
            lat = (float(rng.choice([-1, 1]) * rng.uniform(78, 86)) if polar
                   else float(rng.uniform(-55, 55)))
        else:
            box = TUNING_BOX if role == "tune" else VALIDATION_BOX
            lon, lat = float(rng.uniform(box[0], box[1])), float(rng.uniform(box[2], box[3]))
        if kind == "sim":
            cfg = sim.SimConfig(
                width=size_px, height=size_px, fov_deg=40.0,
                distractor_n1_per_km2=float(rng.choice([0.01, 0.03, 0.05, 0.1])),
                rim_softening=float(rng.uniform(0.02, 0.10)),
                psf_sigma_px=float(rng.uniform(0.5, 1.2)),
                read_noise_e=float(rng.uniform(10, 60)),
                photometry=str(rng.choice(["lunar_lambert", "lunar_lambert", "hapke"])),
                distractor_seed=int(rng.integers(0, 1000)))
            gsd = float(np.exp(rng.uniform(np.log(0.04), np.log(0.4))))
            scene = sim.Scene(lat, lon, sim.altitude_for_gsd(gsd, cfg),
                              off_nadir_deg=float(rng.uniform(0, 25)),
                              look_azimuth_deg=float(rng.uniform(0, 360)),
                              roll_deg=float(rng.uniform(0, 360)),
                              sun_elevation_deg=float(rng.uniform(5, 60)),
                              sun_azimuth_deg=float(rng.uniform(0, 360)),
                              seed=int(rng.integers(0, 2**31)),
                              image_id=f"{kind}-{role}-{index:04d}")
        else:
            cfg = sim.SimConfig(width=size_px, height=size_px, fov_deg=20.0, **WAC_SIM)
            # (a validation view must fit in its box whole: 1.4-2.2 km/px)
            hi = 2.2 if role == "validate" else 3.5
            gsd = float(np.exp(rng.uniform(np.log(1.4), np.log(hi))))
            scene = sim.Scene(lat, lon, sim.altitude_for_gsd(gsd, cfg),
                              off_nadir_deg=float(rng.uniform(0, 10)),
                              look_azimuth_deg=float(rng.uniform(0, 360)),
                              roll_deg=float(rng.uniform(0, 360)),
                              seed=int(rng.integers(0, 2**31)),
                              image_id=f"{kind}-{role}-{index:04d}")
        try:
            pose = sim.scene_pose(scene)
        except Exception:       # noqa: BLE001 (a tilted boresight off the Moon: draw again)
            continue
        lat_f, lon_f = view_footprint(sim.make_camera(cfg), pose)
        if check_view_allowed(lat_f, lon_f, role=role) is None:
            return scene, cfg
    raise RuntimeError(f"no allowed {kind} view for {role} in {max_tries} draws")


def render_view(scene, cfg, *, role: str) -> dict:
    """Render a view and its labels (the rules asserted on its footprint first).

    Returns
    -------
    dict
        ``image`` (H, W) float32 0..1, ``mask`` (H, W) bool, ``uv`` (N, 2), ``d_px`` (N,),
        ``positive`` (N,) bool (False: ignored), ``kind``, ``gsd_km``, ``image_id``.
    """
    from pipeline.simulate import simulate as sim

    assert_view_allowed(sim.make_camera(cfg), sim.scene_pose(scene), role=role)
    r = sim.render_scene(scene, cfg)
    img = r.image.astype(np.float32) / float(2**cfg.bits - 1)
    mask = np.isfinite(r.range_km)
    uv, d, pos = [], [], []
    mosaic = cfg.shading == "mosaic"
    for c in r.craters:
        uv.append((c["ellipse_u_px"], c["ellipse_v_px"]))
        d.append(c["diameter_px"])
        ok = bool(c["visible"]) and (not mosaic or c["diameter_px"] >= WAC_MIN_LABEL_PX)
        pos.append(ok)
    for c in r.hidden:
        uv.append((c["u_px"], c["v_px"]))
        d.append(c["diameter_px"])
        pos.append(True)
    uv = np.asarray(uv, float).reshape(-1, 2)
    d = np.asarray(d, float)
    pos = np.asarray(pos, bool) & _has_contrast(img, mask, uv, d)
    return {"image": img, "mask": mask, "uv": uv, "d_px": d, "positive": pos,
            "kind": "wac" if mosaic else "sim", "image_id": scene.image_id,
            "gsd_km": float(r.truth["gsd_km"]["centre"])}


def _has_contrast(img, mask, uv, d_px, *, min_ratio: float = 0.15) -> np.ndarray:
    """Whether each crater's window (its bounding square) shows any contrast: a crater in a
    shadow or outside the valid area is ignored, not taught as a crater."""
    valid = mask & np.isfinite(img)
    if not valid.any():
        return np.zeros(len(d_px), bool)
    ref = float(np.std(img[valid])) + 1e-9
    H, W = img.shape
    out = np.zeros(len(d_px), bool)
    for i, ((u, v), d) in enumerate(zip(uv, d_px, strict=True)):
        r = max(2.0, 0.6 * d)
        y0, y1 = max(0, int(v - r)), min(H, int(v + r) + 1)
        x0, x1 = max(0, int(u - r)), min(W, int(u + r) + 1)
        if y0 >= y1 or x0 >= x1:
            continue
        win, ok = img[y0:y1, x0:x1], valid[y0:y1, x0:x1]
        out[i] = ok.mean() > 0.5 and float(np.std(win[ok])) >= min_ratio * ref
    return out


def level_targets(shape, uv, d_px, positive) -> np.ndarray:
    """Training targets of one pyramid level.

    Parameters
    ----------
    shape : tuple of int
        (H, W) of the level.
    uv : array_like, shape (N, 2)
        Crater centres in the level's CONVENTIONS pixels.
    d_px : array_like, shape (N,)
        Diameters, px of the level.
    positive : array_like of bool, shape (N,)
        False: a crater to ignore whatever its size.

    Returns
    -------
    ndarray of float32, shape (4, H, W)
        Heat target (0..1), log radius target, heat weight (0 = ignored), radius weight.
    """
    H, W = shape
    heat = np.zeros((H, W), np.float32)
    logr = np.zeros((H, W), np.float32)
    wh = np.ones((H, W), np.float32)
    wr = np.zeros((H, W), np.float32)
    yy, xx = np.mgrid[0:H, 0:W]
    for (u, v), d, p in zip(np.asarray(uv, float).reshape(-1, 2), np.asarray(d_px, float),
                            np.asarray(positive, bool), strict=True):
        r = 0.5 * d
        in_band = BAND_PX[0] <= d <= BAND_PX[1]
        ignore = (not p and d >= IGNORE_PX[0][0]) or any(a <= d < b for a, b in IGNORE_PX)
        if not (in_band and p) and not ignore:
            continue
        if in_band and p:
            s = max(0.8, 0.08 * r)
            R = int(math.ceil(4 * s)) + 1
        else:
            R = int(math.ceil(max(2.0, 0.35 * r)))
        c0, r0 = int(math.floor(u)), int(math.floor(v))
        x0, x1 = max(0, c0 - R), min(W, c0 + R + 1)
        y0, y1 = max(0, r0 - R), min(H, r0 + R + 1)
        if x0 >= x1 or y0 >= y1:
            continue
        dx = xx[y0:y1, x0:x1] + 0.5 - u
        dy = yy[y0:y1, x0:x1] + 0.5 - v
        if in_band and p:
            g = np.exp(-0.5 * (dx * dx + dy * dy) / (s * s)).astype(np.float32)
            sub = heat[y0:y1, x0:x1]
            take = g > sub
            sub[take] = g[take]
            logr[y0:y1, x0:x1][take] = math.log(r)
            wr[y0:y1, x0:x1][take & (g > 0.2)] = 1.0
        else:
            near = (dx * dx + dy * dy) <= R * R
            wh[y0:y1, x0:x1][near] = 0.0
    # a crater's own peak wins over an ignore zone of a neighbour
    wh[heat > 0.05] = 1.0
    return np.stack([heat, logr, wh, wr])


def _levels_of_view(view: dict, *, min_side: int) -> list[dict]:
    out = []
    k = 0
    while min(view["image"].shape) / 2**k >= min_side:
        xk, mk = reduce_level(view["image"], view["mask"], k)
        f = 2.0**k
        t = level_targets(xk.shape, view["uv"] / f, view["d_px"] / f, view["positive"])
        t[2] *= mk
        out.append({"x": xk.astype(np.float16), "m": mk, "t": t.astype(np.float16),
                    "level": k, "kind": view["kind"], "image_id": view["image_id"]})
        k += 1
    return out


def _views(cfg: TrainConfig, role: str, cache: Path, log=print) -> list[dict]:
    """Rendered views of one role (cached as .npz by what made them)."""
    plan = ([("sim", i, cfg.sim_px) for i in range(cfg.n_sim)]
            + [("wac", i, cfg.wac_px) for i in range(cfg.n_wac)]) if role == "train" else \
        ([("sim", i, cfg.sim_px) for i in range(cfg.n_tune_sim)]
         + [("wac", i, cfg.wac_px) for i in range(cfg.n_tune_wac)])
    from pipeline.simulate.simulate import simulator_fingerprint

    fp = simulator_fingerprint()
    out = []
    from tqdm import tqdm

    for kind, i, px in tqdm(plan, desc=f"render {role} views", unit="view"):
        scene, scfg = sample_view(kind, role, i, seed=cfg.seed, size_px=px)
        key = hashlib.sha256(json.dumps([fp, repr(scene), repr(scfg), role]).encode())
        f = cache / f"{kind}-{role}-{i:04d}-{key.hexdigest()[:12]}.npz"
        if f.is_file():
            with np.load(f, allow_pickle=False) as z:
                v = {k: z[k] for k in z.files}
            v["kind"], v["image_id"] = str(v["kind"]), str(v["image_id"])
            v["gsd_km"] = float(v["gsd_km"])
        else:
            v = render_view(scene, scfg, role=role)
            cache.mkdir(parents=True, exist_ok=True)
            tmp = f.with_suffix(".tmp.npz")
            np.savez_compressed(tmp, **v)
            tmp.rename(f)
        v["scene"] = asdict(scene)
        out.append(v)
    return out


def build_dataset(cfg: TrainConfig, cache: Path) -> tuple[list, list, list, list]:
    """Training and tuning views and their pyramid levels with targets.

    Returns
    -------
    train_views, tune_views : list of dict
        Rendered views (:func:`render_view`).
    train_levels, tune_levels : list of dict
        One per view and level: ``x`` (float16 image), ``m`` (mask), ``t`` (targets), ...
    """
    train_views = _views(cfg, "train", cache)
    tune_views = _views(cfg, "tune", cache)
    lv = [lev for v in train_views for lev in _levels_of_view(v, min_side=cfg.crop_px // 2)]
    tl = [lev for v in tune_views for lev in _levels_of_view(v, min_side=cfg.crop_px // 2)]
    return train_views, tune_views, lv, tl


class Batcher:
    """Random augmented crops of the pyramid levels (seeded).

    Parameters
    ----------
    levels : list of dict
        From :func:`build_dataset`.
    crop_px : int
    rng : numpy.random.Generator
    augment : bool, optional
    """

    CONTEXT_PX = 24

    def __init__(self, levels, *, crop_px: int, rng, augment: bool = True):
        self.levels = levels
        self.crop = int(crop_px)
        self.rng = rng
        self.augment = augment
        area = np.array([lev["x"].size for lev in levels], float)
        self.p = area / area.sum()

    def crop_one(self, i: int):
        """One crop of level ``i``: input (crop, crop) and targets (4, crop, crop)."""
        lev = self.levels[i]
        c, ctx, rng = self.crop, self.CONTEXT_PX, self.rng
        x, m, t = lev["x"].astype(np.float32), lev["m"], lev["t"].astype(np.float32)
        H, W = x.shape
        full = c + 2 * ctx
        y0 = int(rng.integers(0, max(1, H - c + 1))) - ctx
        x0 = int(rng.integers(0, max(1, W - c + 1))) - ctx
        xi = np.zeros((full, full), np.float32)
        mi = np.zeros((full, full), bool)
        ti = np.zeros((4, full, full), np.float32)
        sy0, sx0 = max(0, y0), max(0, x0)
        sy1, sx1 = min(H, y0 + full), min(W, x0 + full)
        dy0, dx0 = sy0 - y0, sx0 - x0
        xi[dy0:dy0 + sy1 - sy0, dx0:dx0 + sx1 - sx0] = x[sy0:sy1, sx0:sx1]
        mi[dy0:dy0 + sy1 - sy0, dx0:dx0 + sx1 - sx0] = m[sy0:sy1, sx0:sx1]
        ti[:, dy0:dy0 + sy1 - sy0, dx0:dx0 + sx1 - sx0] = t[:, sy0:sy1, sx0:sx1]
        if self.augment:
            xi = np.clip(xi, 0, 1) ** float(np.exp(rng.uniform(np.log(0.6), np.log(1.6))))
            if rng.random() < 0.3:
                xi = cv2.GaussianBlur(xi, (0, 0), float(rng.uniform(0.5, 1.2)))
            if rng.random() < 0.5:
                sd = float(np.std(xi[mi])) if mi.any() else 0.0
                xi = xi + rng.normal(0, rng.uniform(0.0, 0.15) * sd, xi.shape).astype(np.float32)
        xn = normalise_image(xi, mi)
        sl = slice(ctx, ctx + c)
        xn, ti = xn[sl, sl], ti[:, sl, sl]
        ti[2] *= mi[sl, sl]
        if self.augment:
            k = int(rng.integers(0, 4))
            xn, ti = np.rot90(xn, k), np.rot90(ti, k, axes=(1, 2))
            if rng.random() < 0.5:
                xn, ti = xn[:, ::-1], ti[:, :, ::-1]
        return np.ascontiguousarray(xn), np.ascontiguousarray(ti)

    def batch(self, n: int):
        """``n`` crops: inputs (n, 1, c, c) and targets (n, 4, c, c), float32."""
        idx = self.rng.choice(len(self.levels), size=n, p=self.p)
        xs, ts = zip(*(self.crop_one(int(i)) for i in idx), strict=True)
        return np.stack(xs)[:, None], np.stack(ts)


# ----------------------------------------------------------------------------- the network
def build_unet(channels=(8, 16, 32, 64)):
    """The U-Net (torch): 1 input channel, outputs (heat logit, log radius) at full size.

    Parameters
    ----------
    channels : sequence of int
        Features per level (4 levels: total down-sampling 8 = :data:`ALIGN_PX`).

    Returns
    -------
    torch.nn.Module
        ``forward(x (B, 1, H, W)) -> (B, 2, H, W)``: the heatmap's logit and the log radius.
    """
    import torch
    from torch import nn

    assert len(channels) == 4 and 2 ** (len(channels) - 1) == ALIGN_PX

    def block(cin, cout):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False),
                             nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                             nn.Conv2d(cout, cout, 3, padding=1, bias=False),
                             nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    class UNet(nn.Module):
        def __init__(self):
            super().__init__()
            c = list(channels)
            self.enc = nn.ModuleList([block(1, c[0]), block(c[0], c[1]), block(c[1], c[2]),
                                      block(c[2], c[3])])
            self.dec = nn.ModuleList([block(c[3] + c[2], c[2]), block(c[2] + c[1], c[1]),
                                      block(c[1] + c[0], c[0])])
            self.pool = nn.MaxPool2d(2)
            self.up = nn.Upsample(scale_factor=2, mode="nearest")
            self.head = nn.Conv2d(c[0], 2, 1)
            with torch.no_grad():
                self.head.bias[:] = torch.tensor([-4.0, math.log(8.0)])

        def forward(self, x):
            skips = []
            for i, e in enumerate(self.enc):
                x = e(x if i == 0 else self.pool(x))
                skips.append(x)
            x = skips[-1]
            for d, s in zip(self.dec, skips[-2::-1], strict=True):
                x = d(torch.cat([self.up(x), s], 1))
            return self.head(x)

    return UNet()


def exported_module(model):
    """The U-Net as exported: sigmoid on the heatmap, output ``maps`` (B, 2, H, W), eval mode."""
    import torch
    from torch import nn

    class Exported(nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, x):
            y = self.m(x)
            return torch.cat([torch.sigmoid(y[:, :1]), y[:, 1:]], 1)

    return Exported(model).eval()


def _loss(out, t):
    import torch
    import torch.nn.functional as F

    logit, lr = out[:, 0], out[:, 1]
    y, ly, wh, wr = t[:, 0], t[:, 1], t[:, 2], t[:, 3]
    p = torch.sigmoid(logit)
    bce = F.binary_cross_entropy_with_logits(logit, y, reduction="none")
    n_pos = torch.clamp((y * wr).sum() / 6.0, min=1.0)  # ~ pixels of g > 0.2 per crater
    heat = (bce * (y - p).abs().pow(2) * wh).sum() / n_pos
    rad = ((lr - ly).abs() * wr * y).sum() / torch.clamp((wr * y).sum(), min=1.0)
    return heat + rad, heat.detach(), rad.detach()


def train(cfg: TrainConfig, train_levels, tune_levels, *, log=print) -> tuple[object, dict]:
    """Train the U-Net from scratch (seeded, single-threaded: reproducible on one machine).

    Returns
    -------
    model : torch.nn.Module
        The weights of the step with the lowest tuning loss.
    history : dict
        ``step, train_loss, tune_loss, tune_heat, tune_radius`` lists, ``best_step``,
        ``seconds``, ``n_parameters``.
    """
    import torch
    from tqdm import tqdm

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng([cfg.seed, 7])
    model = build_unet(cfg.channels).to(memory_format=torch.channels_last)
    n_par = sum(p.numel() for p in model.parameters())
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    warm = min(100, cfg.steps // 10 + 1)

    def lr_at(s):
        if s < warm:
            return cfg.lr * (s + 1) / warm
        q = (s - warm) / max(1, cfg.steps - warm)
        return 1e-4 + 0.5 * (cfg.lr - 1e-4) * (1 + math.cos(math.pi * q))

    batcher = Batcher(train_levels, crop_px=cfg.crop_px, rng=rng)
    tb = Batcher(tune_levels, crop_px=cfg.crop_px, rng=np.random.default_rng([cfg.seed, 8]),
                 augment=False)
    tune_x, tune_t = zip(*(tb.batch(cfg.batch) for _ in range(6)), strict=True)
    hist = {"step": [], "train_loss": [], "tune_loss": [], "tune_heat": [], "tune_radius": []}
    best, best_state, run = float("inf"), None, []
    t0 = time.perf_counter()
    bar = tqdm(range(cfg.steps), desc="train", unit="step")
    for step in bar:
        model.train()
        for g in opt.param_groups:
            g["lr"] = lr_at(step)
        x, t = batcher.batch(cfg.batch)
        xt = torch.from_numpy(x).to(memory_format=torch.channels_last)
        loss, _, _ = _loss(model(xt), torch.from_numpy(t))
        opt.zero_grad()
        loss.backward()
        opt.step()
        run.append(loss.item())
        if (step + 1) % cfg.eval_every == 0 or step + 1 == cfg.steps:
            model.eval()
            with torch.no_grad():
                parts = [_loss(model(torch.from_numpy(a)), torch.from_numpy(b))
                         for a, b in zip(tune_x, tune_t, strict=True)]
            tl = float(np.mean([float(p[0]) for p in parts]))
            hist["step"].append(step + 1)
            hist["train_loss"].append(float(np.mean(run)))
            hist["tune_loss"].append(tl)
            hist["tune_heat"].append(float(np.mean([float(p[1]) for p in parts])))
            hist["tune_radius"].append(float(np.mean([float(p[2]) for p in parts])))
            run = []
            if tl < best:
                best = tl
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
                hist["best_step"] = step + 1
            bar.set_postfix(train=f"{hist['train_loss'][-1]:.3f}", tune=f"{tl:.3f}")
    model.load_state_dict(best_state)
    model.eval()
    hist["seconds"] = round(time.perf_counter() - t0, 1)
    hist["n_parameters"] = int(n_par)
    return model, hist


def export_onnx(model, path: Path) -> float:
    """Export the network to ONNX (dynamic H, W) and check OpenCV's output against torch.

    Returns
    -------
    float
        Largest |OpenCV - torch| over a random 200 x 136 input.
    """
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapped = exported_module(model)
    x = torch.zeros(1, 1, 64, 64)
    torch.onnx.export(wrapped, x, str(path), dynamo=False, input_names=["image"],
                      output_names=["maps"], opset_version=17,
                      dynamic_axes={"image": {2: "height", 3: "width"},
                                    "maps": {2: "height", 3: "width"}})
    xi = np.random.default_rng(0).normal(size=(1, 1, 200, 136)).astype(np.float32)
    net = cv2.dnn.readNetFromONNX(str(path))
    net.setInput(xi)
    y_cv = net.forward()
    with torch.no_grad():
        y_t = wrapped(torch.from_numpy(xi)).numpy()
    return float(np.abs(y_cv - y_t).max())


def tune_threshold(views, model_path, *, thresholds=None) -> dict:
    """The confidence threshold with the best F1 (craters >= 10 px) on the tuning views.

    Returns
    -------
    dict
        ``threshold``, and per threshold ``recall, precision, f1`` pooled over the views.
    """
    from pipeline.detect.learned import detect_craters_learned
    from pipeline.evaluate.detect_eval import score

    thresholds = thresholds or [round(x, 2) for x in np.arange(0.1, 0.81, 0.05)]
    dets = [detect_craters_learned(v["image"], mask=v["mask"], threshold=min(thresholds),
                                   model_path=model_path) for v in views]
    table = []
    for th in thresholds:
        tp = nt = nd = tpd = 0
        for v, c in zip(views, dets, strict=True):
            k = c.confidence >= th
            pos = v["positive"]
            s = score(np.c_[c.u_px, c.v_px][k], c.diameter_px[k], v["uv"][pos],
                      v["d_px"][pos], extra_uv=v["uv"][~pos], extra_d=v["d_px"][~pos])
            tp += s["tp"]
            nt += s["n_true"]
            nd += s["n_det"]
            tpd += round(s["precision"] * s["n_det"]) if s["n_det"] else 0
        r = tp / nt if nt else float("nan")
        p = tpd / nd if nd else float("nan")
        f = 2 * r * p / (r + p) if nt and nd and r + p > 0 else float("nan")
        table.append({"threshold": th, "recall": r, "precision": p, "f1": f})
    best = max(table, key=lambda row: -1 if not math.isfinite(row["f1"]) else row["f1"])
    return {"threshold": best["threshold"], "table": table}


def learning_curve_figure(hist: dict, path: Path) -> None:
    """The training and tuning losses against the step (PNG)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.6), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(hist["step"], hist["train_loss"], label="training (mean since last point)")
    ax.plot(hist["step"], hist["tune_loss"], label="tuning views (no augmentation)")
    ax.plot(hist["step"], hist["tune_heat"], ":", label="tuning: heatmap term")
    ax.plot(hist["step"], hist["tune_radius"], ":", label="tuning: log-radius term")
    if "best_step" in hist:
        ax.axvline(hist["best_step"], color="0.6", lw=0.8)
    ax.set_xlabel("step (batch of crops)")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("learned crater detector: learning curve", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
