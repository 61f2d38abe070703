"""Synthetic strips with known answers: poses on a free-fall orbit, catalogue craters with a
known regionally correlated error, tie points, and each frame's single-frame estimate.

A strip of ``n_frames`` nadir frames (the Apollo Metric camera's 1012 px and 672 px focal
length, 25 s apart, 110 km up on a circular orbit under central gravity: about 40 km
baselines, 75 % forward overlap). The catalogue error of each crater is the independent
part of stage ``resect``'s model (``hypot(0.05, 0.03 D)`` km east and north, ``hypot(0.2,
0.035 D)`` km up) plus one regional offset shared by every crater (east, north and up drawn
with ``regional_sigma_km``). Detections carry ``hypot(0.55, 0.011 D_px)`` px of noise, tie
points ``tie_sigma_px``; tie points start on the DEM (here the sphere), ``tie_sigma_h_km``
from their true height. A foreign frame (``foreign``) is a frame whose sidecar time puts it
in the strip but whose image is of a place ``foreign_km`` across the track: its single-frame
fix is right for its own image and wrong for the strip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.block.adjust import (
    GM_MOON_KM3_S2,
    BlockFit,
    BlockFrame,
    BlockOptions,
    CraterTable,
    TieSet,
    adjust_block,
    enu_axes,
)
from pipeline.geometry.camera import FrameCamera, Pose, intersect_sphere, project_world, rays_world
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz

__all__ = ["SyntheticStrip", "synthetic_strip", "single_frame_fit"]

ALT_KM = 110.0
DT_S = 25.0


@dataclass
class SyntheticStrip:
    """A synthetic strip: the block's inputs and the truth.

    Attributes
    ----------
    frames : list of BlockFrame
        Starting at each frame's single-frame estimate.
    craters : CraterTable
        Catalogue points (with their errors) and the independent sigmas.
    ties : TieSet
    R_true, C_true : ndarray, shape (F, 3, 3) and (F, 3)
    single_cov : ndarray, shape (F, 3, 3)
        Position covariance of each single-frame estimate, km^2.
    regional_true_km : ndarray, shape (3,)
        The catalogue's shared offset (ME km): true crater = catalogue - own error - this.
    foreign : int or None
    """

    frames: list
    craters: CraterTable
    ties: TieSet
    R_true: np.ndarray
    C_true: np.ndarray
    single_cov: np.ndarray
    regional_true_km: np.ndarray
    foreign: int | None = None


def _nadir(C, along):
    up = C / np.linalg.norm(C)
    east = along - (along @ up) * up
    east /= np.linalg.norm(east)
    north = np.cross(up, east)
    return np.array([east, -north, -up])


def single_frame_fit(frame: BlockFrame, craters: CraterTable) -> BlockFit:
    """A frame alone, the independent catalogue error as its only catalogue model: the
    single-frame fix of stage ``resect`` (crater offsets marginalised)."""
    return adjust_block([frame], craters,
                        options=BlockOptions(regional_sigma_xy_km=0.0, orbit=False,
                                             loss="linear"))


def synthetic_strip(seed: int, *, n_frames: int = 4, lat_deg: float = -20.0,
                    lon_deg: float = 145.0, crater_density_km2: float = 1.2e-3,
                    regional_sigma_km=(0.25, 0.25, 0.05), n_ties: int = 400,
                    tie_sigma_px: float = 0.5, tie_sigma_h_km: float = 0.1,
                    foreign: int | None = None, foreign_km: float = 8.0) -> SyntheticStrip:
    """A strip with known poses and a known regionally correlated catalogue error.

    Parameters
    ----------
    seed : int
        Everything random comes from ``numpy.random.default_rng(seed)``.
    n_frames : int, optional
    lat_deg, lon_deg : float, optional
        Where the strip starts (it runs east), deg.
    crater_density_km2 : float, optional
        Catalogue craters (4-25 km) per km^2.
    regional_sigma_km : sequence of 3 floats, optional
        Sigma of the regional offset's east, north and up, km.
    n_ties : int, optional
        Ground points; each becomes a tie point where two or more frames see it.
    tie_sigma_px, tie_sigma_h_km : float, optional
    foreign : int, optional
        Index of a frame to make foreign.
    foreign_km : float, optional
        How far across the track the foreign frame's image lies.

    Returns
    -------
    SyntheticStrip
    """
    rng = np.random.default_rng(seed)
    cam = FrameCamera(1012, 1012, 672.2, 672.2, 506.0, 506.0)
    r = R_MOON_KM + ALT_KM
    omega = np.sqrt(GM_MOON_KM3_S2 / r ** 3)
    p0 = latlon_to_xyz(np.array([lat_deg]), np.array([lon_deg]), np.array([0.0]))[0]
    u1 = p0 / np.linalg.norm(p0)
    east = np.cross([0.0, 0.0, 1.0], u1)
    east /= np.linalg.norm(east)
    tilt = Rotation.from_rotvec(u1 * np.deg2rad(rng.uniform(-20, 20))).as_matrix()
    u2 = tilt @ east
    times = DT_S * np.arange(n_frames) + rng.uniform(-0.5, 0.5, n_frames)
    C_true = np.array([r * (np.cos(omega * t) * u1 + np.sin(omega * t) * u2) for t in times])
    vel = np.array([np.cos(omega * t) * u2 - np.sin(omega * t) * u1 for t in times])
    R_true = np.array([Rotation.from_rotvec(rng.normal(0, 0.003, 3)).as_matrix()
                       @ _nadir(C, v) for C, v in zip(C_true, vel, strict=True)])
    C_img = C_true.copy()
    if foreign is not None:
        cross = np.cross(C_true[foreign] / r, vel[foreign])
        C_img[foreign] = C_true[foreign] + foreign_km * cross

    # catalogue craters over the strip, with their errors
    half = 0.6 * ALT_KM * cam.width / cam.fx
    length = np.linalg.norm(C_true[-1] - C_true[0]) * R_MOON_KM / r
    area = (2 * half + length) * (2 * half + 2 * foreign_km * (foreign is not None))
    M = max(int(rng.poisson(crater_density_km2 * area)), 8)
    s_along = rng.uniform(-half, length + half, M)
    s_cross = rng.uniform(-half - foreign_km * (foreign is not None),
                          half + foreign_km * (foreign is not None), M)
    axis_cross = np.cross(u1, u2)
    ang_a, ang_c = s_along / R_MOON_KM, s_cross / R_MOON_KM
    dirs = (np.cos(ang_a)[:, None] * u1 + np.sin(ang_a)[:, None] * u2) * np.cos(ang_c)[:, None] \
        + np.sin(ang_c)[:, None] * axis_cross
    X_true = dirs * R_MOON_KM
    D = np.exp(rng.uniform(np.log(4.0), np.log(25.0), M))
    s_xy = np.hypot(0.05, 0.03 * D)
    s_h = np.hypot(0.2, np.minimum(0.035 * D, 1.1))
    E = enu_axes(X_true)
    own = np.einsum("mk,mkj->mj", rng.normal(size=(M, 3)) * np.c_[s_xy, s_xy, s_h], E)
    E0 = enu_axes(np.mean(X_true, axis=0, keepdims=True))[0]
    regional = (rng.normal(size=3) * np.asarray(regional_sigma_km, float)) @ E0
    X_cat = X_true + own + regional
    craters = CraterTable(X_cat, s_xy, s_h)

    frames, single_cov = [], []
    gsd = ALT_KM / cam.fx
    for i in range(n_frames):
        pose = Pose.from_center(R_true[i], C_img[i])
        uv, front = project_world(cam, pose, X_true)
        d_px = D / gsd
        k = np.flatnonzero(front & np.all((uv > d_px[:, None] / 2)
                                          & (uv < cam.width - d_px[:, None] / 2), axis=1))
        sig = np.hypot(0.55, 0.011 * d_px[k])
        obs = uv[k] + rng.normal(size=(len(k), 2)) * sig[:, None]
        R0 = Rotation.from_rotvec(rng.normal(0, 0.003, 3)).as_matrix() @ R_true[i]
        start = BlockFrame(cam, R0, C_img[i] + rng.normal(0, 1.0, 3), obs, k, sig, times[i])
        one = single_frame_fit(start, craters)
        frames.append(BlockFrame(cam, one.R[0], one.C[0], obs, k, sig, times[i]))
        single_cov.append(one.position_cov(0))

    # tie points: ground points with a height the DEM (the sphere) does not know
    a_t = rng.uniform(-half, length + half, n_ties) / R_MOON_KM
    c_t = rng.uniform(-half, half, n_ties) / R_MOON_KM
    h_t = rng.normal(0, tie_sigma_h_km, n_ties)
    dirs_t = (np.cos(a_t)[:, None] * u1 + np.sin(a_t)[:, None] * u2) * np.cos(c_t)[:, None] \
        + np.sin(c_t)[:, None] * axis_cross
    G = dirs_t * (R_MOON_KM + h_t)[:, None]
    seen = []
    for i in range(n_frames):
        uv, front = project_world(cam, Pose.from_center(R_true[i], C_img[i]), G)
        ok = front & np.all((uv > 5) & (uv < cam.width - 5), axis=1)
        seen.append((np.flatnonzero(ok), uv))
    count = np.zeros(n_ties, int)
    for k, _ in seen:
        count[k] += 1
    keep = np.flatnonzero(count >= 2)
    idx = {int(g): j for j, g in enumerate(keep)}
    fr, pt, uvs = [], [], []
    first = {}
    for i, (k, uv) in enumerate(seen):
        for g in k:
            if int(g) in idx:
                fr.append(i)
                pt.append(idx[int(g)])
                uvs.append(uv[g] + rng.normal(0, tie_sigma_px, 2))
                first.setdefault(idx[int(g)], (i, len(uvs) - 1))
    uvs = np.array(uvs).reshape(-1, 2)
    X0 = np.zeros((len(keep), 3))
    for j, (i, row) in first.items():
        o, d = rays_world(cam, Pose.from_center(frames[i].R0, frames[i].C0), uvs[row:row + 1])
        X0[j] = intersect_sphere(o, d)[0]
    ties = TieSet(X0, np.array(fr, int), np.array(pt, int), uvs,
                  np.full(len(fr), tie_sigma_px), tie_sigma_h_km)
    return SyntheticStrip(frames, craters, ties, R_true, C_true, np.array(single_cov),
                          regional, foreign)
