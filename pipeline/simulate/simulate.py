"""Image simulator with ground truth: orbital frames of the real Moon, rendered.

A scene (:class:`Scene`: where the camera looks from, how it is tilted, where the Sun is) and
a configuration (:class:`SimConfig`: camera, surface, photometry, sensor) give an image, its
``selenofix.image/1`` sidecar (the navigation prior perturbed by a seeded error) and a truth
file (true pose, visible catalogue craters with their projected rim ellipses, GSD, Sun).

The surface is the LOLA DEM (:mod:`pipeline.geometry.dem`, sampled bicubically) plus

* the topography of the real catalogue craters (:mod:`pipeline.simulate.crater_profile`) at their
  catalogue positions and diameters; craters the DEM already resolves (D >= ``dem_resolved_km``)
  get only the part the DEM lacks (profile minus its DEM-scale blur);
* distractor craters from a size-frequency distribution, **not** in the catalogue: a fixed
  hidden population seeded per 1x1 deg tile, so overlapping images agree;
* fractal roughness (seeded);

with the albedo of the Clementine 750 nm or LROC WAC mosaic, shaded by a lunar photometric
function with cast shadows (:mod:`pipeline.simulate.render`), ray-cast per pixel through the
(distorted) camera, blurred, noised and quantised. ``shading="mosaic"`` drapes the WAC mosaic
itself (real albedo and real shading) on LOLA instead: the real-texture views.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import warnings
from dataclasses import asdict, dataclass, field, fields, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation
from skimage.measure import EllipseModel

from pipeline.core.config import DEFAULT_DEM, resource_path
from pipeline.core.errors import InputError
from pipeline.geometry.camera import FrameCamera, Pose, project_world, rays_world
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz, wrap_lon_deg, xyz_to_latlon
from pipeline.simulate import crater_profile as cp
from pipeline.simulate import render

REPO = Path(__file__).resolve().parents[2]
DATA = resource_path("data")
SHARED = (REPO / ".." / "shared" / "data").resolve()
ALBEDO_FILES = {
    "clementine": DATA / "albedo" / "clementine_750nm.jpg",
    "wac": DATA / "albedo" / "wac_global_2560.jpg",
    "wac_full": SHARED / "mosaics" / "wac_global.jpg",
}
#: Most rays (pixels x supersample^2) one rendering casts: a 4096 x 4096 frame. Memory grows
#: about 0.85 GB per million rays (a 2048 x 2048 frame: 3.5 GB peak, measured): about 14 GB.
MAX_RAYS = 4096 * 4096
#: Highest camera altitude the simulator renders, km (the sidecar takes up to 10^6 km from the
#: centre; from 10^5 km the Moon is a few per cent of a 30 deg field).
MAX_ALT_KM = 1e5
#: Smallest image side the simulator renders, px.
MIN_SIDE_PX = 8
TRUTH_SCHEMA = "selenofix.truth/1"
HIDDEN_COLUMNS = ("lat_deg", "lon_deg", "diameter_km", "u_px", "v_px", "a_px", "b_px",
                  "diameter_px")
SIM_TIME_UTC = "2000-01-01T12:00:00.000Z"
TRUTH_COLUMNS = ("catalogue_id", "source", "lat_deg", "lon_deg", "diameter_km", "depth_km",
                 "u_px", "v_px", "ellipse_u_px", "ellipse_v_px", "a_px", "b_px", "angle_deg",
                 "diameter_px", "rim_visible_fraction", "incidence_deg", "drawn", "visible")


@dataclass(frozen=True)
class Scene:
    """Where the camera is and where the Sun is.

    Attributes
    ----------
    lat_deg, lon_deg : float
        Ground point on the boresight (planetocentric, east longitude).
    alt_km : float
        Camera altitude above the reference sphere (``R_MOON_KM``), km.
    off_nadir_deg : float
        Angle between the boresight and the camera's nadir.
    look_azimuth_deg : float
        Azimuth (from north, towards east) in which the tilted camera looks.
    roll_deg : float
        Rotation of the image about the boresight (0: north up at the target).
    sun_elevation_deg, sun_azimuth_deg : float
        The Sun seen from the target point (azimuth from north towards east).
    seed : int
        Seeds noise, roughness and the prior error.
    image_id : str
    """

    lat_deg: float
    lon_deg: float
    alt_km: float
    off_nadir_deg: float = 0.0
    look_azimuth_deg: float = 0.0
    roll_deg: float = 0.0
    sun_elevation_deg: float = 30.0
    sun_azimuth_deg: float = 90.0
    seed: int = 0
    image_id: str = "SIM-0000"


@dataclass(frozen=True)
class SimConfig:
    """How to render (camera, surface, photometry, sensor, prior error).

    ``f_px`` overrides ``fov_deg`` (full horizontal field of view). ``shading`` is
    ``"model"`` (albedo x photometric function, cast shadows) or ``"mosaic"`` (the albedo
    mosaic's own values: WAC drape). ``albedo`` names a mosaic (``clementine``, ``wac``,
    ``wac_full``, ``flat``) or is a path to an equirectangular -180..180 image.
    """

    width: int = 1024
    height: int = 1024
    fov_deg: float = 30.0
    f_px: float | None = None
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    dem_path: str | None = None
    catalogue_path: str | None = None
    photometry: str = "lunar_lambert"
    shading: str = "model"
    albedo: str = "clementine"
    albedo_scale: float = 0.3
    albedo_offset: float = 0.03
    catalogue_craters: bool = True
    catalogue_sources: tuple = ()
    catalogue_max_diameter_km: float = 700.0
    dem_resolved_km: float = 30.0
    rim_softening: float = 0.04
    depth_mode: str = "population"
    distractors: bool = True
    distractor_seed: int = 0
    distractor_n1_per_km2: float = 0.01
    distractor_slope: float = -2.0
    distractor_min_km: float = 0.3
    distractor_max_km: float = 5.0
    roughness_rms_slope_deg: float = 4.0
    roughness_hurst: float = 0.85
    oversample: float = 1.25
    max_grid_cells: int = 4000
    max_cells_per_pixel: float = 3.0
    shadows: bool = True
    step_cells: float = 1.0
    supersample: int = 1
    bits: int = 8
    psf_sigma_px: float = 0.7
    read_noise_e: float = 20.0
    full_well_e: float = 20000.0
    fiducials: bool = False
    prior_position_sigma_km: float = 2.0
    prior_attitude_sigma_deg: float = 0.3
    truth_min_diameter_px: float = 4.0
    truth_sources: tuple = ()

    @classmethod
    def from_dict(cls, d: dict, *, path=None) -> SimConfig:
        """Build from a mapping, refusing unknown keys (InputError naming the key)."""
        known = {f.name: f for f in fields(cls)}
        defaults = cls()
        kwargs = {}
        for key, value in d.items():
            if key not in known:
                raise InputError(path, f"unknown simulator setting {key!r}")
            default = getattr(defaults, key)
            if isinstance(default, tuple):
                if not isinstance(value, list | tuple) or not all(isinstance(v, str)
                                                                   for v in value):
                    raise InputError(path, f"simulator setting {key!r} must be a list of names")
                value = tuple(value)
            elif isinstance(default, bool):
                if not isinstance(value, bool):
                    raise InputError(path, f"simulator setting {key!r} must be true or false")
            elif isinstance(default, int | float) and not (value is None and default is None):
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise InputError(path, f"simulator setting {key!r} must be a number, got "
                                     f"{value!r}")
                value = type(default)(value) if isinstance(default, float) else value
                if isinstance(default, int) and value != int(value):
                    raise InputError(path, f"simulator setting {key!r} must be an integer")
                value = int(value) if isinstance(default, int) else value
            elif isinstance(default, str) and not isinstance(value, str):
                raise InputError(path, f"simulator setting {key!r} must be a string")
            kwargs[key] = value
        try:
            return replace(cls(), **kwargs)
        except (TypeError, ValueError) as exc:
            raise InputError(path, f"bad simulator setting: {exc}") from None


@dataclass
class Rendering:
    """A rendered image with everything known about it."""

    image: np.ndarray
    radiance: np.ndarray
    camera: FrameCamera
    pose: Pose
    sun_direction: np.ndarray
    sidecar: dict
    truth: dict
    craters: list = field(default_factory=list)
    timings_s: dict = field(default_factory=dict)
    range_km: np.ndarray | None = None
    hidden: list = field(default_factory=list)


# ----------------------------------------------------------------------------- geometry
def local_axes(lat_deg: float, lon_deg: float):
    """Unit up, north and east vectors (ME) at a point, each shape (3,)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    up = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])
    east = np.array([-math.sin(lon), math.cos(lon), 0.0])
    north = np.cross(up, east)
    return up, north, east


def sun_direction(lat_deg: float, lon_deg: float, elevation_deg: float,
                  azimuth_deg: float) -> np.ndarray:
    """Unit vector towards the Sun (ME) for a Sun elevation/azimuth seen from a point."""
    up, north, east = local_axes(lat_deg, lon_deg)
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    s = math.sin(el) * up + math.cos(el) * (math.cos(az) * north + math.sin(az) * east)
    return s / np.linalg.norm(s)


def scene_pose(scene: Scene) -> Pose:
    """True camera pose of a scene: at ``alt_km``, boresight on the target, north up."""
    for name in ("lat_deg", "lon_deg", "alt_km", "off_nadir_deg", "look_azimuth_deg",
                 "roll_deg", "sun_elevation_deg", "sun_azimuth_deg"):
        if not math.isfinite(getattr(scene, name)):
            raise InputError(None, f"scene {name} must be a finite number, got "
                                   f"{getattr(scene, name)}")
    if not 0 < scene.alt_km <= MAX_ALT_KM:
        raise InputError(None, f"altitude must be in (0, {MAX_ALT_KM:g}] km, got {scene.alt_km} km")
    if abs(scene.lat_deg) > 90 or abs(scene.sun_elevation_deg) > 90:
        raise InputError(None, f"latitude and Sun elevation must be in [-90, 90] deg, got "
                               f"{scene.lat_deg}, {scene.sun_elevation_deg}")
    if not 0 <= scene.off_nadir_deg < 80:
        raise InputError(None, f"off-nadir angle must be in [0, 80) deg, got {scene.off_nadir_deg}")
    up, north, east = local_axes(scene.lat_deg, scene.lon_deg)
    target = R_MOON_KM * up
    rc = R_MOON_KM + scene.alt_km
    theta = math.radians(scene.off_nadir_deg)
    sin_e = rc * math.sin(theta) / R_MOON_KM
    if sin_e >= 1.0:
        raise InputError(None, "the tilted boresight misses the Moon (lower the off-nadir angle)")
    gamma = math.asin(sin_e) - theta            # angle at the Moon's centre, target -> camera
    az = math.radians(scene.look_azimuth_deg)
    back = -(math.cos(az) * north + math.sin(az) * east)   # camera sits opposite the look
    cam_dir = math.cos(gamma) * up + math.sin(gamma) * back
    C = rc * cam_dir
    z = target - C
    z /= np.linalg.norm(z)
    ref = north - (north @ z) * z
    if np.linalg.norm(ref) < 1e-6:
        ref = east - (east @ z) * z
    y = -ref / np.linalg.norm(ref)
    x = np.cross(y, z)
    R = np.stack([x, y, z])
    if scene.roll_deg:
        R = Rotation.from_rotvec([0.0, 0.0, math.radians(scene.roll_deg)]).as_matrix() @ R
    return Pose.from_center(R, C)


def make_camera(cfg: SimConfig) -> FrameCamera:
    """The simulated frame camera (square pixels, principal point at the centre)."""
    if cfg.f_px is not None and not 0 < cfg.f_px < math.inf:
        raise InputError(None, f"f_px must be a positive focal length, px, got {cfg.f_px}")
    if not cfg.f_px and not 0 < cfg.fov_deg < 180:
        raise InputError(None, f"the field of view must be in (0, 180) deg, got {cfg.fov_deg}")
    f = cfg.f_px if cfg.f_px else 0.5 * cfg.width / math.tan(math.radians(0.5 * cfg.fov_deg))
    return FrameCamera(cfg.width, cfg.height, f, f, cfg.width / 2.0, cfg.height / 2.0,
                       k1=cfg.k1, k2=cfg.k2, p1=cfg.p1, p2=cfg.p2)


def altitude_for_gsd(gsd_km: float, cfg: SimConfig) -> float:
    """Nadir altitude that gives a ground sample distance, km."""
    return gsd_km * make_camera(cfg).fx


# ----------------------------------------------------------------------------- data access
@lru_cache(maxsize=4)
def _dem(path: str):
    from pipeline.geometry.dem import open_dem

    return open_dem(path)


_POLE_PAD = 4


@lru_cache(maxsize=4)
def _dem_grid(path: str):
    dem = _dem(path)
    if dem.geometry != "cylindrical":
        return None
    lat, lon, z = dem.grid()
    z = np.nan_to_num(z, nan=0.0)
    if abs(abs(lat[0]) + abs(lat[1] - lat[0]) / 2 - 90.0) < 1e-6 and z.shape[1] % 2 == 0:
        # Global grid: pad PAD rows beyond each pole with the rows across it (longitude + 180)
        # so that the bicubic stencil near a pole reads the right heights.
        half = z.shape[1] // 2
        top = np.roll(z[_POLE_PAD - 1::-1], half, axis=1)
        bottom = np.roll(z[:-_POLE_PAD - 1:-1], half, axis=1)
        z = np.concatenate([top, z, bottom])
        lat = np.concatenate([lat[0] - (lat[1] - lat[0]) * np.arange(_POLE_PAD, 0, -1), lat,
                              lat[-1] + (lat[1] - lat[0]) * np.arange(1, _POLE_PAD + 1)])
    return lat, lon, z


def dem_heights(dem_path: str, lat_deg, lon_deg) -> np.ndarray:
    """DEM heights (km) by bicubic interpolation on a global cylindrical DEM.

    Bicubic (not the DEM module's bilinear) so that the 7.6 km cells of LDEM_4 do not show as
    facets in the shading; other DEM geometries fall back to :meth:`Dem.height_km`.
    """
    g = _dem_grid(dem_path)
    if g is None:
        return np.nan_to_num(_dem(dem_path).height_km(lat_deg, lon_deg), nan=0.0)
    lat_c, lon_c, z = g
    dlat, dlon = lat_c[1] - lat_c[0], lon_c[1] - lon_c[0]
    row = (np.asarray(lat_deg) - lat_c[0]) / dlat
    col = np.mod(np.asarray(lon_deg) - lon_c[0], 360.0) / dlon
    return ndimage.map_coordinates(z, [row, col], order=3, mode="grid-wrap", prefilter=True)


@lru_cache(maxsize=4)
def _mosaic(path: str) -> np.ndarray:
    from pipeline.io.imageio import read_image

    img, _ = read_image(path)
    return np.nan_to_num(img, nan=0.0).astype(np.float32)


def albedo_path(name: str) -> Path:
    """Path of a named albedo mosaic (or a path given as is)."""
    if name in ALBEDO_FILES:
        p = ALBEDO_FILES[name]
        if name == "wac_full" and not p.exists():
            p = ALBEDO_FILES["wac"]
        return p
    p = Path(name)
    if not p.exists():
        raise InputError(p, "albedo mosaic not found")
    return p


def sample_mosaic(path: Path, lat_deg, lon_deg) -> np.ndarray:
    """Bilinear sample of an equirectangular (-180..180, 90..-90) mosaic, its DN values."""
    img = _mosaic(str(path))
    h, w = img.shape
    col = (np.mod(np.asarray(lon_deg) + 180.0, 360.0)) / 360.0 * w - 0.5
    row = (90.0 - np.asarray(lat_deg)) / 180.0 * h - 0.5
    return ndimage.map_coordinates(img, [row, col], order=1, mode="grid-wrap", prefilter=False)


@lru_cache(maxsize=2)
def _catalogue(path: str | None):
    from pipeline.catalogue.catalogue import load_catalogue

    return load_catalogue(path)


def file_sha256(path: Path) -> str:
    """SHA-256 of a file, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


#: What a rendering depends on besides its scene and configuration: the simulator's code and
#: the data it draws (paths relative to the repository).
FINGERPRINT_SOURCES = ("pipeline/simulate/simulate.py", "pipeline/simulate/render.py",
                       "pipeline/simulate/crater_profile.py", "pipeline/correct/photometry.py",
                       "pipeline/geometry/camera.py", "pipeline/geometry/dem.py",
                       "pipeline/catalogue/catalogue.py", "pipeline/geometry/selenography.py")
FINGERPRINT_DATA = ("data/albedo", "data/catalogue", "data/dem", "data/photometry")


def simulator_fingerprint(suites_path: str | Path | None = None) -> str:
    """A short hash of everything a suite's renders depend on besides the scene draw.

    SHA-256 over the simulator's source files (:data:`FINGERPRINT_SOURCES`), the files under
    :data:`FINGERPRINT_DATA` and the suites file, first 16 hex digits. :func:`render_suite`
    writes it into ``index.json``; a cache of renders whose fingerprint differs is stale
    (:func:`suite_is_current`).

    Parameters
    ----------
    suites_path : str or Path, optional
        The suites file (default ``configs/suites.yaml``).

    Returns
    -------
    str
    """
    h = hashlib.sha256()
    files = [REPO / f for f in FINGERPRINT_SOURCES]
    for d in FINGERPRINT_DATA:
        files += sorted(p for p in resource_path(d).rglob("*") if p.is_file())
    files.append(Path(suites_path) if suites_path is not None else DEFAULT_SUITES)
    for f in files:
        h.update(f.name.encode())
        h.update(bytes.fromhex(file_sha256(f)))
    return h.hexdigest()[:16]


def suite_is_current(index: str | Path, *, n: int, suites_path: str | Path | None = None) -> bool:
    """True when the suite of ``index`` has at least ``n`` renders made by this simulator.

    Image ``i`` of a suite depends only on ``(seed, i)`` (:func:`suite_scenes`), so a suite
    rendered with more images holds the smaller one.

    Parameters
    ----------
    index : str or Path
        The ``index.json`` written by :func:`render_suite` (or a copy of it).
    n : int
        Number of images wanted (the first ``n``).
    suites_path : str or Path, optional

    Returns
    -------
    bool
    """
    index = Path(index)
    if not index.is_file():
        return False
    try:
        doc = json.loads(index.read_text())
    except (OSError, ValueError):
        return False
    return (int(doc.get("n", 0)) >= n
            and doc.get("fingerprint") == simulator_fingerprint(suites_path))


# ----------------------------------------------------------------------------- surface
def fractal_roughness(shape, cell_km: float, *, rms_slope_deg: float, hurst: float,
                      rng: np.random.Generator, cutoff_km: float = 15.0) -> np.ndarray:
    """Self-affine random heights (km) with a given RMS slope at a 100 m baseline.

    Spectral synthesis: white noise filtered by ``k^-(H + 1)``; the RMS slope over a
    baseline L then scales as ``L^(H - 1)`` and is ``rms_slope_deg`` at L = 0.1 km.
    Wavelengths beyond ``cutoff_km`` are taken out (``1 - exp(-(k cutoff)^2)``): the DEM
    holds the real relief at those scales (LDEM_4: 7.6 km cells).

    Parameters
    ----------
    shape : (int, int)
    cell_km : float
        Grid spacing, km.
    rms_slope_deg : float
    hurst : float
        Hurst exponent (0.8-0.95 for the lunar surface at metre to km scales).
    rng : numpy.random.Generator
    cutoff_km : float, optional
        Longest wavelength kept, km.

    Returns
    -------
    ndarray, shape ``shape``
    """
    ny, nx = shape
    noise = rng.standard_normal((ny, nx))
    ky = np.fft.fftfreq(ny)[:, None]
    kx = np.fft.rfftfreq(nx)[None, :]
    k = np.hypot(kx, ky)
    k[0, 0] = 1.0
    spec = np.fft.rfft2(noise) * k ** -(hurst + 1.0)
    spec *= 1.0 - np.exp(-(k * cutoff_km / cell_km) ** 2)
    spec[0, 0] = 0.0
    z = np.fft.irfft2(spec, s=(ny, nx))
    slope = np.sqrt(0.5 * (np.mean(np.diff(z, axis=0) ** 2) + np.mean(np.diff(z, axis=1) ** 2)))
    want = math.tan(math.radians(rms_slope_deg)) * (cell_km / 0.1) ** (hurst - 1.0) * cell_km
    return z * (want / slope) if slope > 0 else z


def _tile_seed(seed: int, i_lat: int, i_lon: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, i_lat + 90, i_lon + 180, 4])


def distractor_craters(lat_deg: np.ndarray, lon_deg: np.ndarray, cfg: SimConfig):
    """The hidden (non-catalogue) crater population over the 1x1 deg tiles of an area.

    Parameters
    ----------
    lat_deg, lon_deg : ndarray
        Sample points of the area (any shape); every tile that holds one is populated.
    cfg : SimConfig

    Returns
    -------
    lat, lon, diameter_km : ndarray, shape (K,)
    ids : list of str
    """
    tiles = np.unique(np.stack([np.floor(lat_deg).ravel(), np.floor(lon_deg).ravel()], -1)
                      .astype(int), axis=0)
    lats, lons, dias, ids = [], [], [], []
    for i_lat, i_lon in tiles:
        rng = _tile_seed(cfg.distractor_seed, int(i_lat), int(i_lon))
        s0, s1 = math.sin(math.radians(i_lat)), math.sin(math.radians(min(i_lat + 1, 90)))
        area = R_MOON_KM**2 * math.radians(1.0) * (s1 - s0)
        d = cp.sample_sfd(area, d_min_km=cfg.distractor_min_km, d_max_km=cfg.distractor_max_km,
                          n1_per_km2=cfg.distractor_n1_per_km2, slope=cfg.distractor_slope,
                          rng=rng)
        la = np.degrees(np.arcsin(s0 + rng.random(d.size) * (s1 - s0)))
        lo = i_lon + rng.random(d.size)
        lats.append(la)
        lons.append(lo)
        dias.append(d)
        ids += [f"hidden:{i_lat}:{i_lon}:{k}" for k in range(d.size)]
    if not dias:
        return np.zeros(0), np.zeros(0), np.zeros(0), []
    return np.concatenate(lats), wrap_lon_deg(np.concatenate(lons)), np.concatenate(dias), ids


SOURCE_PRIORITY = ("wang2022", "head2010", "lroc", "salamuniccar", "iau2015", "iau2025")


def cross_source_duplicates(xyz_km: np.ndarray, diameter_km: np.ndarray, source,
                            *, max_dist_frac: float = 0.5, max_ratio: float = 1.5) -> np.ndarray:
    """Flag the lower-priority member of catalogue pairs that are one crater twice.

    The unified catalogue merges duplicates within 0.25 D; a few pairs from different sources
    remain (centres within ``max_dist_frac`` of the smaller D, diameters within
    ``max_ratio``). Drawing both would put two overlapping craters where the Moon has one:
    the simulator draws the member of the higher-priority source (the catalogue's own order,
    wang2022 > head2010 > lroc > salamuniccar > iau2015).

    Returns
    -------
    ndarray of bool, shape (N,)
        True for the members not to draw.
    """
    from scipy.spatial import cKDTree

    n = len(diameter_km)
    out = np.zeros(n, dtype=bool)
    if n < 2:
        return out
    rank = np.array([SOURCE_PRIORITY.index(s) if s in SOURCE_PRIORITY else len(SOURCE_PRIORITY)
                     for s in source])
    near = cKDTree(xyz_km).query_ball_point(xyz_km, max_dist_frac * np.asarray(diameter_km))
    pairs = [(a, b) for a, nb in enumerate(near) for b in nb if b > a]
    for a, b in pairs:
        if source[a] == source[b]:
            continue
        lo, hi = sorted((diameter_km[a], diameter_km[b]))
        if hi / lo > max_ratio or np.linalg.norm(xyz_km[a] - xyz_km[b]) > max_dist_frac * lo:
            continue
        out[b if (rank[a], -diameter_km[a]) <= (rank[b], -diameter_km[b]) else a] = True
    return out


def stamp_craters(grid: render.LocalGrid, dirs: np.ndarray, height_km: np.ndarray,
                  centres: np.ndarray, diameter_km: np.ndarray, depth_km: np.ndarray, *,
                  dem_resolved_km: float, dem_sigma_km: float, softening: float = 0.0,
                  min_cells: float = 1.5) -> int:
    """Add crater profiles into a heightfield, in place.

    Parameters
    ----------
    grid : LocalGrid
    dirs : ndarray, shape (rows, cols, 3)
        Unit directions of the cells (``grid.directions()``).
    height_km : ndarray, shape (rows, cols)
        Modified in place.
    centres : ndarray, shape (K, 3)
        Unit vectors of the crater centres.
    diameter_km, depth_km : ndarray, shape (K,)
    dem_resolved_km : float
        Craters at least this large are in the DEM already: add profile minus its blur.
    dem_sigma_km : float
        The DEM's blur (Gaussian sigma), km.
    softening : float, optional
        Rim degradation, fraction of D (:func:`pipeline.simulate.crater_profile.profile_table`).
    min_cells : float, optional
        Skip craters smaller than this many cells.

    Returns
    -------
    int
        Number of craters stamped.
    """
    ny, nx = grid.shape
    gx, gy = grid.to_gnomonic(centres)
    cols, rows = grid.to_index(gx, gy)
    kx, ky = grid.cell_km()
    # the local cell size where each crater sits (non-uniform grids: coarse far away)
    local = np.maximum(kx[np.clip(np.nan_to_num(cols, nan=0.0), 0, nx - 1).astype(int)],
                       ky[np.clip(np.nan_to_num(rows, nan=0.0), 0, ny - 1).astype(int)])
    stamped = 0
    for k in range(centres.shape[0]):
        dk = float(diameter_km[k])
        if not np.isfinite(gx[k]) or dk < min_cells * local[k]:
            continue
        scale = (1.0 + gx[k] ** 2 + gy[k] ** 2) / R_MOON_KM
        resolved = dk >= dem_resolved_km
        # A crater the DEM resolves differs from its blur only near the rim.
        extent = (2.0 * 0.5 * dk + 3.0 * dem_sigma_km) if resolved else cp.EJECTA_END * 0.5 * dk
        reach = extent * scale                      # gnomonic units
        (ca, cb), (ra, rb) = grid.to_index(np.array([gx[k] - reach, gx[k] + reach]),
                                           np.array([gy[k] - reach, gy[k] + reach]))
        c0, c1 = max(int(ca) - 1, 0), min(int(cb) + 3, nx)
        r0, r1 = max(int(ra) - 1, 0), min(int(rb) + 3, ny)
        if c0 >= c1 or r0 >= r1:
            continue
        cos_ang = np.clip(dirs[r0:r1, c0:c1] @ centres[k], -1.0, 1.0)
        rn = R_MOON_KM * np.arccos(cos_ang) / (0.5 * dk)
        # The radial profile through a lookup table: one np.interp per crater.
        r_tab, tab = cp.profile_table(dk, float(depth_km[k]), softening=softening,
                                      blur_sigma_km=dem_sigma_km if resolved else 0.0)
        prof = np.interp(rn, r_tab, tab, right=0.0)
        height_km[r0:r1, c0:c1] += prof
        stamped += 1
    return stamped


def _footprint_points(camera, pose: Pose, radius_km: float, n_edge: int = 24):
    """Border and centre pixels, their rays and ground points (limb points for misses)."""
    u = (np.arange(n_edge + 1) / n_edge) * camera.width
    v = (np.arange(n_edge + 1) / n_edge) * camera.height
    uu, vv = np.meshgrid(u, v)
    uv = np.stack([uu.ravel(), vv.ravel()], -1)
    o, d = rays_world(camera, pose, uv)
    b = np.einsum("ij,ij->i", o, d)
    disc = b * b - (np.einsum("ij,ij->i", o, o) - radius_km**2)
    t = np.where(disc >= 0, -b - np.sqrt(np.abs(disc)), -b)
    X = o + t[:, None] * d
    hit = disc >= 0
    X[~hit] *= radius_km / np.linalg.norm(X[~hit], axis=1, keepdims=True)
    return uv, o, d, X, hit


def _axis_spacing(lo: float, hi: float, coord: np.ndarray, spacing: np.ndarray,
                  n_bins: int = 48):
    """Wanted cell size along one axis: the finest sample spacing near each coordinate."""
    edges = np.linspace(lo, hi, n_bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    b = np.clip(np.searchsorted(edges, coord) - 1, 0, n_bins - 1)
    want = np.full(n_bins, np.nan)
    np.fmin.at(want, b, spacing)
    have = np.isfinite(want)
    want = np.interp(centres, centres[have], want[have])
    want = ndimage.minimum_filter1d(want, 5, mode="nearest")     # conservative, smooth
    return centres, want


def _build_grid(centre, sun, bounds, gx, gy, gsd_km, cfg: SimConfig, n_pixels: int):
    """The heightfield grid: cells of the local GSD / oversample, within the cell budget.

    Uniform when the wanted cell size varies little over the footprint; otherwise each axis
    is spaced by the finest GSD seen near that coordinate (oblique views: fine near the
    camera, coarse far away). At most ``max_cells_per_pixel`` cells per image pixel and
    ``max_grid_cells`` along a side.
    """
    x_lo, x_hi, y_lo, y_hi = bounds
    ok = np.isfinite(gsd_km) & np.isfinite(gx) & np.isfinite(gy)
    want = (gsd_km[ok] if ok.any() else np.array([1.0])) / cfg.oversample / R_MOON_KM
    budget = cfg.max_cells_per_pixel * n_pixels
    if ok.sum() < 4 or want.max() < 1.3 * want.min():
        step = float(want.min())
        area = (x_hi - x_lo) * (y_hi - y_lo)
        step = max(step, math.sqrt(area / budget), max(x_hi - x_lo, y_hi - y_lo)
                   / cfg.max_grid_cells)
        return render.make_grid(centre, sun, half_extent=(0.5 * (x_hi - x_lo),
                                                          0.5 * (y_hi - y_lo)), step=step,
                                offset=(0.5 * (x_lo + x_hi), 0.5 * (y_lo + y_hi)))
    cx, wx = _axis_spacing(x_lo, x_hi, gx[ok], want)
    cy, wy = _axis_spacing(y_lo, y_hi, gy[ok], want)
    scale = 1.0
    for _ in range(8):
        xs = render.variable_axis(x_lo, x_hi, lambda x, s=scale: s * np.interp(x, cx, wx))
        ys = render.variable_axis(y_lo, y_hi, lambda y, s=scale: s * np.interp(y, cy, wy))
        n = xs.size * ys.size
        if n <= budget and max(xs.size, ys.size) <= cfg.max_grid_cells:
            break
        scale *= max(math.sqrt(n / budget), max(xs.size, ys.size) / cfg.max_grid_cells) * 1.02
    return render.make_grid_axes(centre, sun, xs, ys)


def _pixel_gsd_km(camera, pose: Pose, uv: np.ndarray, radius_km: float) -> np.ndarray:
    o, d = rays_world(camera, pose, np.concatenate([uv, uv + [1.0, 0.0]]))
    b = np.einsum("ij,ij->i", o, d)
    disc = b * b - (np.einsum("ij,ij->i", o, o) - radius_km**2)
    t = -b - np.sqrt(np.where(disc >= 0, disc, np.nan))
    X = o + t[:, None] * d
    n = uv.shape[0]
    return np.linalg.norm(X[n:] - X[:n], axis=1)


# ----------------------------------------------------------------------------- render
def check_render_size(width: int, height: int, *, supersample: int = 1) -> None:
    """Refuse, before any work, an image the simulator cannot render on a workstation.

    Raises
    ------
    InputError
        When a side is under :data:`MIN_SIDE_PX`, the supersampling is under 1, or the rays
        (``width x height x supersample^2``) are over :data:`MAX_RAYS`.
    """
    if int(supersample) < 1:
        raise InputError(None, f"supersample must be >= 1, got {supersample}")
    if min(width, height) < MIN_SIDE_PX:
        raise InputError(None, f"a {width} x {height} px image: the simulator renders sides of "
                               f"{MIN_SIDE_PX} px or more")
    rays = width * height * int(supersample) ** 2
    if rays > MAX_RAYS:
        raise InputError(None, f"a {width} x {height} px image at supersample {supersample} casts "
                               f"{rays / 1e6:.0f} M rays, over the simulator's "
                               f"{MAX_RAYS / 1e6:.1f} M (4096 x 4096; it would need about "
                               f"{0.85 * rays / 1e6:.0f} GB of memory)")


def render_scene(scene: Scene, cfg: SimConfig | None = None, *, camera=None,
                 pose: Pose | None = None, sun: np.ndarray | None = None) -> Rendering:
    """Render one scene.

    Parameters
    ----------
    scene : Scene
        Target, altitude, tilt, Sun and seed (``camera``/``pose``/``sun`` override it).
    cfg : SimConfig, optional
    camera : FrameCamera or ApolloMetricCamera, optional
        A camera to use instead of :func:`make_camera` (e.g. the Apollo Metric camera).
    pose : Pose, optional
        A true pose to use instead of :func:`scene_pose`.
    sun : array_like, shape (3,), optional
        Unit vector towards the Sun (ME) instead of the scene's elevation/azimuth.

    Returns
    -------
    Rendering
    """
    import time

    cfg = cfg or SimConfig()
    tick = time.process_time()
    timings = {}

    def lap(name):
        nonlocal tick
        now = time.process_time()
        timings[name] = round(now - tick, 4)
        tick = now

    camera = camera if camera is not None else make_camera(cfg)
    check_render_size(camera.width, camera.height, supersample=cfg.supersample)
    pose = pose if pose is not None else scene_pose(scene)
    s = np.asarray(sun, dtype=float) if sun is not None else sun_direction(
        scene.lat_deg, scene.lon_deg, scene.sun_elevation_deg, scene.sun_azimuth_deg)
    s = s / np.linalg.norm(s)
    dem_path = str(Path(cfg.dem_path) if cfg.dem_path else DEFAULT_DEM)
    rng = np.random.default_rng([int(scene.seed) & 0xFFFFFFFF, 1])

    # --- the grid: footprint (with relief margin), finest GSD, Sun-aligned gnomonic axes
    uv_s, o_s, d_s, X_s, hit_s = _footprint_points(camera, pose, R_MOON_KM)
    lat_s, lon_s, _ = xyz_to_latlon(X_s)
    h_s = dem_heights(dem_path, lat_s, lon_s)
    h_lo, h_hi = float(h_s.min()) - 3.0, float(h_s.max()) + 3.0
    uv_s, o_s, d_s, X_s, hit_s = _footprint_points(camera, pose, R_MOON_KM + h_lo)
    centre_ray = rays_world(camera, pose, np.array([[camera.width / 2, camera.height / 2]]))
    centre = X_s[hit_s].mean(axis=0) if hit_s.any() else X_s.mean(axis=0)
    oc, dc = centre_ray[0][0], centre_ray[1][0]
    b = float(oc @ dc)
    disc = b * b - (float(oc @ oc) - R_MOON_KM**2)
    if disc >= 0:                      # the boresight meets the Moon: centre the grid there
        centre = oc + (-b - math.sqrt(disc)) * dc
    grid0 = render.make_grid(centre, s, half_extent=(1e-3, 1e-3), step=1e-3)
    gx, gy = grid0.to_gnomonic(X_s)
    normals = X_s / np.linalg.norm(X_s, axis=1, keepdims=True)
    cos_e = np.clip(-np.einsum("ij,ij->i", d_s, normals), 0.05, 1.0)
    tan_e = np.sqrt(1.0 - cos_e**2) / cos_e
    margin = min(float(np.max(tan_e)) * (h_hi - h_lo), 200.0) / R_MOON_KM + 1e-4
    x_lo, x_hi = np.nanmin(gx) - margin, np.nanmax(gx) + margin
    y_lo, y_hi = np.nanmin(gy) - margin, np.nanmax(gy) + margin
    use = hit_s if hit_s.any() else np.ones_like(hit_s)
    gsd = _pixel_gsd_km(camera, pose, uv_s[use], R_MOON_KM + h_hi)
    grid = _build_grid(centre, s, (x_lo, x_hi, y_lo, y_hi), gx[use], gy[use], gsd, cfg,
                       camera.width * camera.height)
    dirs = grid.directions()
    lat_g = np.degrees(np.arcsin(np.clip(dirs[..., 2], -1.0, 1.0)))
    lon_g = np.degrees(np.arctan2(dirs[..., 1], dirs[..., 0]))
    lap("grid")

    # --- heights: DEM + catalogue craters + hidden craters + roughness
    height = dem_heights(dem_path, lat_g, lon_g)
    lap("dem")
    dgrid = _dem_grid(dem_path)
    dem_cell_km = (R_MOON_KM * math.radians(abs(dgrid[0][1] - dgrid[0][0]))
                   if dgrid is not None else 7.58)
    dem_sigma = 0.5 * dem_cell_km
    cat_rows = np.zeros(0, dtype=np.int64)
    catalogue = None
    if cfg.catalogue_craters or cfg.truth_sources is not None:
        catalogue = _catalogue(cfg.catalogue_path)
        reach = float(np.max(np.linalg.norm(dirs[[0, 0, -1, -1], [0, -1, 0, -1]] - grid.centre,
                                             axis=1))) * R_MOON_KM
        cat_rows = catalogue.select_xyz(grid.centre * R_MOON_KM, reach + 50.0)
    cat_depth = np.zeros(0)
    n_cat = 0
    duplicates: set = set()
    if cat_rows.size:
        dia = catalogue.column("diameter_km")[cat_rows]
        keep = (dia <= cfg.catalogue_max_diameter_km) & (dia >= 1.5 * grid.step_km)
        if cfg.catalogue_sources:
            keep &= np.isin(catalogue.column("source")[cat_rows], list(cfg.catalogue_sources))
        cat_rows = cat_rows[keep]
        ids = catalogue.column("id")[cat_rows].tolist()
        dia = catalogue.column("diameter_km")[cat_rows]
        cat_depth = cp.crater_depth_km(dia, crater_ids=ids, mode=cfg.depth_mode)
        if "depth_km" in catalogue.table.schema.names and cfg.depth_mode == "population":
            measured = catalogue.column("depth_km")[cat_rows].astype(float)
            ok = np.isfinite(measured) & (measured > 0)
            cat_depth = np.where(ok, measured, cat_depth)
        if cfg.catalogue_craters and cfg.shading == "model":
            xyz = np.stack([catalogue.column(c)[cat_rows] for c in ("x_km", "y_km", "z_km")], -1)
            cen = xyz / np.linalg.norm(xyz, axis=1, keepdims=True)
            dup = cross_source_duplicates(xyz, dia, catalogue.column("source")[cat_rows])
            order = np.argsort(-dia)
            order = order[~dup[order]]
            duplicates = {str(ids[k]) for k in np.nonzero(dup)[0]}
            n_cat = stamp_craters(grid, dirs, height, cen[order], dia[order], cat_depth[order],
                                  dem_resolved_km=cfg.dem_resolved_km, dem_sigma_km=dem_sigma,
                                  softening=cfg.rim_softening)
    lap("catalogue_craters")
    n_hidden = 0
    hidden = ()
    if cfg.distractors and cfg.shading == "model":
        sub = (slice(None, None, 8), slice(None, None, 8))
        hla, hlo, hd, hids = distractor_craters(lat_g[sub], lon_g[sub], cfg)
        if hd.size:
            hx = latlon_to_xyz(hla, hlo, radius_km=1.0)
            inx, iny = grid.to_gnomonic(hx)
            ci, ri = grid.to_index(inx, iny)
            keep = ((hd >= 1.5 * grid.step_km) & (ci >= 0) & (ci < grid.shape[1])
                    & (ri >= 0) & (ri < grid.shape[0]))
            kept_ids = [h for h, k in zip(hids, keep, strict=True) if k]
            hdep = cp.crater_depth_km(hd[keep], crater_ids=kept_ids,
                                      mode=cfg.depth_mode, seed=cfg.distractor_seed)
            n_hidden = stamp_craters(grid, dirs, height, hx[keep], hd[keep], hdep,
                                     dem_resolved_km=np.inf, dem_sigma_km=dem_sigma,
                                     softening=cfg.rim_softening)
            hidden = (hla[keep], hlo[keep], hd[keep], hx[keep])
    lap("hidden_craters")
    if cfg.roughness_rms_slope_deg > 0 and cfg.shading == "model":
        rough = fractal_roughness(grid.shape, grid.step_km,
                                  rms_slope_deg=cfg.roughness_rms_slope_deg,
                                  hurst=cfg.roughness_hurst, rng=rng)
        height += rough     # (on a non-uniform grid: per cell, i.e. smoother far away)
    lap("roughness")

    # --- radiance of every cell
    C = pose.center_km
    if cfg.albedo == "flat":
        albedo = np.full(grid.shape, 0.12)
        alb_file = None
    else:
        alb_file = albedo_path(cfg.albedo)
        dn = sample_mosaic(alb_file, lat_g, lon_g)
        albedo = cfg.albedo_offset + cfg.albedo_scale * dn / 255.0
    if cfg.shading == "mosaic":
        radiance = albedo.astype(np.float32)
        pos = render.surface_positions(grid, height)
        to_cam = C - pos
        cos_e_g = np.einsum("ijk,ijk->ij", render.surface_normals(pos), to_cam) / np.linalg.norm(
            to_cam, axis=-1)
        radiance = np.where(cos_e_g > 0, radiance, 0.0).astype(np.float32)
    elif cfg.shading == "model":
        radiance, _ = render.shade(grid, height, albedo, s, C, model=cfg.photometry, dirs=dirs,
                                   shadows=cfg.shadows)
    else:
        raise InputError(None, f"unknown shading {cfg.shading!r} (model or mosaic)")
    lap("shade")

    # --- cast one ray per pixel (or ss x ss per pixel, averaged: anti-aliasing)
    W, H = camera.width, camera.height
    ss = int(cfg.supersample)
    sub = (np.arange(ss) + 0.5) / ss
    uu, vv = np.meshgrid((np.arange(W)[:, None] + sub[None, :]).ravel(),
                         (np.arange(H)[:, None] + sub[None, :]).ravel())
    uv = np.stack([uu.ravel(), vv.ravel()], -1)
    o, d = rays_world(camera, pose, uv)
    col, row, t_hit = render.cast_rays(grid, height, o, d, step_cells=cfg.step_cells)
    lap("rays")
    img = ndimage.map_coordinates(radiance, [np.nan_to_num(row, nan=-10.0),
                                             np.nan_to_num(col, nan=-10.0)],
                                  order=1, mode="constant", cval=0.0, prefilter=False)
    img = img.reshape(H, ss, W, ss).mean(axis=(1, 3)).astype(np.float32)
    if ss > 1:
        # Per pixel: the mean of the sub-samples' surface points (sky where all are sky).
        X = (o + t_hit[:, None] * d).reshape(H, ss, W, ss, 3)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)     # all-sky pixels
            X = np.nanmean(X, axis=(1, 3))
        o, d = rays_world(camera, pose, np.stack(np.meshgrid(np.arange(W) + 0.5,
                                                             np.arange(H) + 0.5), -1)
                          .reshape(-1, 2))
        X = X.reshape(-1, 3)
        t_hit = np.where(np.all(np.isfinite(X), axis=1), np.linalg.norm(X - o, axis=1), np.nan)
        col = np.where(np.isfinite(t_hit), 0.0, np.nan)
    image, exposure = render.apply_sensor(img, rng=rng, bits=cfg.bits,
                                          psf_sigma_px=cfg.psf_sigma_px,
                                          read_noise_e=cfg.read_noise_e,
                                          full_well_e=cfg.full_well_e)
    fid = fiducial_positions(W, H) if cfg.fiducials else np.zeros((0, 2))
    if cfg.fiducials:
        image = render.draw_fiducials(image, fid, size_px=max(3, W // 100), value=2**cfg.bits - 1)
    lap("sensor")

    # --- truth
    craters = crater_truth(camera, pose, catalogue, cat_rows, cat_depth, grid, height, s, cfg)
    for row in craters:
        row["drawn"] = cfg.shading == "mosaic" or (cfg.catalogue_craters
                                                   and row["catalogue_id"] not in duplicates)
        if cfg.shading == "model" and not row["drawn"]:
            row["visible"] = False      # a cross-source duplicate: its twin is drawn instead
    hidden = hidden_crater_truth(camera, pose, grid, height, *hidden) if hidden else []
    lap("truth")
    hit_points = o + t_hit[:, None] * d
    truth, sidecar = _documents(scene, cfg, camera, pose, s, grid, height, col, hit_points,
                                craters, hidden, n_cat, n_hidden, exposure, fid, dem_path,
                                alb_file, rng)
    rng_img = t_hit.reshape(H, W).astype(np.float32)
    return Rendering(image=image, radiance=img, camera=camera, pose=pose, sun_direction=s,
                     sidecar=sidecar, truth=truth, craters=craters, timings_s=timings,
                     range_km=rng_img, hidden=hidden)


def fiducial_positions(width: int, height: int) -> np.ndarray:
    """Eight fiducial marks: the four corners and the four side middles, 3% in from the edge."""
    m = 0.03
    xs = np.array([m, 0.5, 1 - m, 1 - m, 1 - m, 0.5, m, m]) * width
    ys = np.array([m, m, m, 0.5, 1 - m, 1 - m, 1 - m, 0.5]) * height
    return np.stack([xs, ys], -1)


def _rim_directions(centre_unit: np.ndarray, radius_km: float, n: int = 72) -> np.ndarray:
    ref = np.array([0.0, 0.0, 1.0]) if abs(centre_unit[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t1 = np.cross(ref, centre_unit)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(centre_unit, t1)
    alpha = radius_km / R_MOON_KM
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    p = (np.cos(alpha) * centre_unit[None, :]
         + np.sin(alpha) * (np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2))
    return p


def crater_truth(camera, pose: Pose, catalogue, rows: np.ndarray, depth_km: np.ndarray,
                 grid: render.LocalGrid, height_km: np.ndarray, sun: np.ndarray,
                 cfg: SimConfig) -> list:
    """Catalogue craters in the image with their projected rim ellipses and visibility.

    The rim circle (radius D/2 on the sphere, at the rendered rim height) is projected through
    the camera (distortion included) and an ellipse fitted to it (skimage ``EllipseModel``);
    the rim's visible fraction comes from casting rays at its points and comparing the hit
    distance with the distance to the point.

    Returns
    -------
    list of dict
        One per crater whose centre projects into the image (keys :data:`TRUTH_COLUMNS`).
    """
    out = []
    if catalogue is None or rows.size == 0:
        return out
    if cfg.truth_sources:
        keep = np.isin(catalogue.column("source")[rows], list(cfg.truth_sources))
        rows, depth_km = rows[keep], depth_km[keep]
    xyz = np.stack([catalogue.column(c)[rows] for c in ("x_km", "y_km", "z_km")], -1)
    cen = xyz / np.linalg.norm(xyz, axis=1, keepdims=True)
    dia = catalogue.column("diameter_km")[rows]
    ids = catalogue.column("id")[rows]
    src = catalogue.column("source")[rows]
    lat = catalogue.column("lat_deg")[rows]
    lon = catalogue.column("lon_deg")[rows]
    gx, gy = grid.to_gnomonic(cen)
    ci, ri = grid.to_index(gx, gy)
    h_c = render.bilinear(height_km, ci, ri)
    W, H = camera.width, camera.height
    for k in range(rows.size):
        if not np.isfinite(h_c[k]):
            continue
        # The rim circle at the rendered surface: heights looked up under each rim point.
        rim_dirs = _rim_directions(cen[k], 0.5 * dia[k])
        rx, ry = grid.to_gnomonic(rim_dirs)
        rc, rr = grid.to_index(rx, ry)
        rim_h = render.bilinear(height_km, rc, rr)
        if not np.all(np.isfinite(rim_h)):
            rim_h = np.full(rim_dirs.shape[0], float(np.nanmean(rim_h)) if np.isfinite(
                rim_h).any() else float(h_c[k]))
        rim = rim_dirs * (R_MOON_KM + rim_h)[:, None]
        centre_pt = cen[k] * (R_MOON_KM + float(np.mean(rim_h)))
        uv_c, front_c = project_world(camera, pose, centre_pt[None])
        if not front_c[0] or not np.all(np.isfinite(uv_c)):
            continue
        u, v = uv_c[0]
        if not (0 <= u < W and 0 <= v < H):
            continue
        uv_r, front_r = project_world(camera, pose, rim)
        if not np.all(front_r) or not np.all(np.isfinite(uv_r)):
            continue
        model = EllipseModel.from_estimate(uv_r)
        if not model:
            continue
        a, b = (float(x) for x in model.axis_lengths)
        theta = float(model.theta)
        if b > a:
            a, b, theta = b, a, theta + 0.5 * np.pi
        angle = math.degrees(theta) % 180.0
        up = cen[k]
        inc = math.degrees(math.acos(np.clip(float(up @ sun), -1.0, 1.0)))
        inside = (uv_r[:, 0] >= 0) & (uv_r[:, 0] < W) & (uv_r[:, 1] >= 0) & (uv_r[:, 1] < H)
        row = {
            "catalogue_id": str(ids[k]), "source": str(src[k]),
            "lat_deg": float(lat[k]), "lon_deg": float(lon[k]),
            "diameter_km": float(dia[k]), "depth_km": round(float(depth_km[k]), 4),
            "u_px": float(u), "v_px": float(v),
            "ellipse_u_px": float(model.center[0]), "ellipse_v_px": float(model.center[1]),
            "a_px": a, "b_px": b, "angle_deg": angle, "diameter_px": a + b,
            "incidence_deg": round(inc, 3),
        }
        tol = max(0.25 * float(depth_km[k]), 1.5 * grid.step_km)
        out.append((row, rim, inside, tol))
    if not out:
        return []
    # Visibility of the rim points: one batched ray cast for all craters.
    rims = np.concatenate([o[1] for o in out])
    origins = np.broadcast_to(pose.center_km, rims.shape)
    dvec = rims - origins
    dist = np.linalg.norm(dvec, axis=1)
    _, _, t_hit = render.cast_rays(grid, height_km, origins, dvec, step_cells=1.0)
    rows = []
    start = 0
    for row, rim, inside, tol in out:
        sl = slice(start, start + rim.shape[0])
        start += rim.shape[0]
        vis = inside & np.isfinite(t_hit[sl]) & (t_hit[sl] > dist[sl] - tol)
        row["rim_visible_fraction"] = round(float(vis.mean()), 3)
        row["visible"] = bool(row["rim_visible_fraction"] >= 0.5 and row["incidence_deg"] < 90.0
                              and row["diameter_px"] >= cfg.truth_min_diameter_px)
        rows.append(row)
    return rows


def ground_sample_distance_map(camera, pose: Pose, range_km: np.ndarray) -> np.ndarray:
    """Ground distance (km) between the surface points seen by each pixel and its neighbours.

    Parameters
    ----------
    camera, pose
    range_km : ndarray, shape (H, W)
        Ray-cast distance to the surface per pixel (NaN: sky).

    Returns
    -------
    ndarray, shape (H, W)
        Mean of the distances to the right and lower neighbours (edge pixels use the left and
        upper ones); NaN where a point is missing.
    """
    H, W = range_km.shape
    uu, vv = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    o, d = rays_world(camera, pose, np.stack([uu.ravel(), vv.ravel()], -1))
    return _gsd_from_points((o + range_km.reshape(-1, 1).astype(float) * d).reshape(H, W, 3))


def _gsd_from_points(X: np.ndarray) -> np.ndarray:
    du = np.linalg.norm(np.diff(X, axis=1), axis=-1)
    dv = np.linalg.norm(np.diff(X, axis=0), axis=-1)
    du = np.concatenate([du, du[:, -1:]], axis=1)
    dv = np.concatenate([dv, dv[-1:, :]], axis=0)
    return 0.5 * (du + dv)


def sun_azimuth_in_image(camera, pose: Pose, sun: np.ndarray) -> float:
    """Direction towards the Sun in the image at its centre: ``atan2(dv, du)``, degrees.

    The image-plane direction of a 1 km step on the ground (at the boresight's ground point)
    towards the Sun's azimuth; NaN when the centre ray misses the Moon.
    """
    o, d = rays_world(camera, pose, np.array([[camera.width / 2.0, camera.height / 2.0]]))
    b = float(o[0] @ d[0])
    disc = b * b - (float(o[0] @ o[0]) - R_MOON_KM**2)
    if disc < 0:
        return float("nan")
    X = o[0] + (-b - math.sqrt(disc)) * d[0]
    up = X / np.linalg.norm(X)
    horiz = sun - (sun @ up) * up
    if np.linalg.norm(horiz) < 1e-9:
        return float("nan")
    X2 = X + horiz / np.linalg.norm(horiz)
    uv, _ = project_world(camera, pose, np.stack([X, X2]))
    du, dv = uv[1] - uv[0]
    return float(math.degrees(math.atan2(dv, du)))


def hidden_crater_truth(camera, pose: Pose, grid: render.LocalGrid, height_km: np.ndarray,
                        lat_deg, lon_deg, diameter_km, centres) -> list:
    """The hidden (non-catalogue) craters whose centre is in the image, projected.

    Each rim is represented by 8 points at the rendered height; ``a_px``/``b_px`` are the
    largest/smallest distance of their projections from the projected centre (an
    approximation of the ellipse, enough to tell a detection of a hidden crater from a false
    one).

    Returns
    -------
    list of dict
        ``lat_deg, lon_deg, diameter_km, u_px, v_px, a_px, b_px, diameter_px``.
    """
    if len(diameter_km) == 0:
        return []
    n_az = 8
    ref = np.where(np.abs(centres[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t1 = np.cross(ref, centres)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(centres, t1)
    alpha = (0.5 * np.asarray(diameter_km) / R_MOON_KM)[:, None, None]
    phi = np.linspace(0.0, 2.0 * np.pi, n_az, endpoint=False)[None, :, None]
    dirs = np.concatenate([centres[:, None, :], np.cos(alpha) * centres[:, None, :]
                           + np.sin(alpha) * (np.cos(phi) * t1[:, None, :]
                                              + np.sin(phi) * t2[:, None, :])], axis=1)
    gx, gy = grid.to_gnomonic(dirs)
    ci, ri = grid.to_index(gx, gy)
    h = np.nan_to_num(render.bilinear(height_km, ci.ravel(), ri.ravel()), nan=0.0)
    pts = dirs.reshape(-1, 3) * (R_MOON_KM + h)[:, None]
    uv, front = project_world(camera, pose, pts)
    uv = uv.reshape(-1, n_az + 1, 2)
    front = front.reshape(-1, n_az + 1).all(axis=1)
    W, H = camera.width, camera.height
    c = uv[:, 0]
    inside = front & np.all(np.isfinite(uv), axis=(1, 2)) & (c[:, 0] >= 0) & (c[:, 0] < W) \
        & (c[:, 1] >= 0) & (c[:, 1] < H)
    rad = np.linalg.norm(uv[:, 1:] - c[:, None, :], axis=2)
    out = []
    for k in np.nonzero(inside)[0]:
        a, b = float(rad[k].max()), float(rad[k].min())
        out.append({"lat_deg": round(float(lat_deg[k]), 5), "lon_deg": round(float(lon_deg[k]), 5),
                    "diameter_km": round(float(diameter_km[k]), 4),
                    "u_px": round(float(c[k, 0]), 3), "v_px": round(float(c[k, 1]), 3),
                    "a_px": round(a, 3), "b_px": round(b, 3), "diameter_px": round(a + b, 3)})
    return out


def _perturbed_prior(pose: Pose, cfg: SimConfig, rng: np.random.Generator):
    dC = rng.normal(0.0, cfg.prior_position_sigma_km, 3)
    rv = rng.normal(0.0, math.radians(cfg.prior_attitude_sigma_deg), 3)
    R = Rotation.from_rotvec(rv).as_matrix() @ pose.R
    return pose.center_km + dC, R, dC, rv


def _documents(scene, cfg, camera, pose, s, grid, height, col, hit_points, craters, hidden,
               n_cat, n_hidden, exposure, fid, dem_path, alb_file, rng):
    W, H = camera.width, camera.height
    C = pose.center_km
    lat_c, lon_c, alt_c = xyz_to_latlon(C[None])
    prior_C, prior_R, dC, rv = _perturbed_prior(pose, cfg, rng)
    cam_dict = camera.to_dict()
    sidecar = {
        "schema": "selenofix.image/1", "image_id": scene.image_id, "time_utc": SIM_TIME_UTC,
        "camera": cam_dict,
        "prior": {"frame": "MOON_ME", "position_km": prior_C.tolist(),
                  "position_sigma_km": float(max(cfg.prior_position_sigma_km, 1e-6)),
                  "cam_from_world_rotation": prior_R.tolist(),
                  "attitude_sigma_deg": float(max(cfg.prior_attitude_sigma_deg, 1e-6))},
        "sun": {"frame": "MOON_ME", "direction": s.tolist()},
        "simulated": True,
    }
    if len(fid):
        sidecar["fiducials_px"] = np.round(fid, 3).tolist()
    # GSD on the rendered surface: ground distance between the points seen by neighbours
    hit_frac = float(np.isfinite(col).mean())
    gsd_map = _gsd_from_points(hit_points.reshape(H, W, 3))
    finite = gsd_map[np.isfinite(gsd_map)]
    gsd = {"centre": float(gsd_map[H // 2, W // 2]), "grid_cell": grid.step_km}
    if finite.size:
        gsd.update({"p05": float(np.percentile(finite, 5)), "median": float(np.median(finite)),
                    "p95": float(np.percentile(finite, 95))})
    # Sun angles at the footprint's centre (the boresight's ground point when it has one)
    t_lat, t_lon, _ = xyz_to_latlon(grid.centre[None] * R_MOON_KM)
    up, north, east = local_axes(float(t_lat[0]), float(t_lon[0]))
    sun_image_az = sun_azimuth_in_image(camera, pose, s)
    truth = {
        "schema": TRUTH_SCHEMA, "image_id": scene.image_id,
        "scene": asdict(scene),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "camera": cam_dict,
        "frame": "MOON_ME", "position_km": C.tolist(),
        "cam_from_world_rotation": pose.R.tolist(),
        "pose": {"latitude_deg": float(lat_c[0]), "longitude_deg": float(lon_c[0]),
                 "altitude_km": float(alt_c[0])},
        "prior_error": {"position_km": dC.tolist(), "rotation_vector_deg":
                        np.degrees(rv).tolist()},
        "sun": {"frame": "MOON_ME", "direction": s.tolist(),
                "target_lat_lon_deg": [float(t_lat[0]), float(t_lon[0])],
                "elevation_deg_at_target": math.degrees(math.asin(np.clip(s @ up, -1, 1))),
                "azimuth_deg_at_target": math.degrees(math.atan2(s @ east, s @ north)) % 360.0,
                "image_azimuth_deg": sun_image_az},
        "gsd_km": gsd,
        "surface": {"dem": Path(dem_path).name, "albedo": None if alb_file is None else
                    Path(alb_file).name, "catalogue_craters_stamped": n_cat,
                    "hidden_craters_stamped": n_hidden, "grid_shape": list(grid.shape),
                    "height_range_km": [float(np.min(height)), float(np.max(height))],
                    "pixels_on_surface": hit_frac},
        "sensor": exposure,
        "fiducials_px": np.round(fid, 3).tolist(),
        "craters": craters,
        "hidden_craters_in_image": len(hidden),
        "hidden_craters_file": f"{scene.image_id}.hidden_craters.csv",
        "hidden_craters": hidden,
    }
    return truth, sidecar


# ----------------------------------------------------------------------------- output
def _json_bytes(doc) -> bytes:
    return (json.dumps(doc, indent=1, sort_keys=True, allow_nan=True) + "\n").encode()


def write_rendering(r: Rendering, out_dir: str | Path) -> dict:
    """Write ``<id>.png`` (8 bit) or ``<id>.tif`` (12/16 bit), ``<id>.json`` (sidecar),
    ``<id>.truth.json``, ``<id>.truth_craters.csv`` and ``<id>.hidden_craters.csv``; returns
    the paths."""
    from pipeline.io.imageio import write_png, write_tiff
    from pipeline.io.sidecar import check_sidecar, write_json_atomic

    out = Path(out_dir)
    iid = r.sidecar["image_id"]
    # the sidecar is checked before any file is written: no image without its sidecar
    side = out / f"{iid}.json"
    plain_sidecar, _ = check_sidecar(r.sidecar, side)
    out.mkdir(parents=True, exist_ok=True)
    if r.image.dtype == np.uint8:
        img_path = out / f"{iid}.png"
        write_png(img_path, r.image)
    else:
        img_path = out / f"{iid}.tif"
        write_tiff(img_path, r.image)
    write_json_atomic(side, plain_sidecar)
    truth_path = out / f"{iid}.truth.json"
    truth_path.write_bytes(_json_bytes(r.truth))
    csv_path = out / f"{iid}.truth_craters.csv"
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(TRUTH_COLUMNS), lineterminator="\n")
    w.writeheader()
    for row in r.craters:
        w.writerow({k: (f"{row[k]:.4f}" if isinstance(row[k], float) else row[k])
                    for k in TRUTH_COLUMNS})
    csv_path.write_text(buf.getvalue())
    hidden_path = out / f"{iid}.hidden_craters.csv"
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(HIDDEN_COLUMNS), lineterminator="\n")
    w.writeheader()
    for row in r.hidden:
        w.writerow(row)
    hidden_path.write_text(buf.getvalue())
    return {"image": img_path, "sidecar": side, "truth": truth_path, "craters": csv_path,
            "hidden": hidden_path}


# ----------------------------------------------------------------------------- suites
DEFAULT_SUITES = resource_path("configs/suites.yaml")


def load_suites(path: str | Path | None = None) -> dict:
    """Read the suite definitions (``configs/suites.yaml``) with ``yaml.safe_load``.

    Returns
    -------
    dict
        ``{"regions": {name: [[lat0, lat1, lon0, lon1], ...]}, "suites": {name: {...}}}``.
    """
    import yaml

    path = Path(path) if path is not None else DEFAULT_SUITES
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(path, f"unreadable suites file ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("suites"), dict):
        raise InputError(path, "a suites file needs a 'suites' mapping")
    doc.setdefault("regions", {})
    return doc


def _draw(spec, rng: np.random.Generator, key: str, path):
    """A value from a suite spec: scalar, [lo, hi] uniform, {log: [lo, hi]}, {choice: [...]}."""
    if isinstance(spec, bool | int | float | str) or spec is None:
        return spec
    if isinstance(spec, list) and len(spec) == 2 and all(isinstance(v, int | float) for v in spec):
        return float(rng.uniform(spec[0], spec[1]))
    if isinstance(spec, dict) and len(spec) == 1:
        (kind, val), = spec.items()
        if kind == "choice" and isinstance(val, list) and val:
            return val[int(rng.integers(len(val)))]
        if kind == "log" and isinstance(val, list) and len(val) == 2:
            return float(math.exp(rng.uniform(math.log(val[0]), math.log(val[1]))))
    raise InputError(path, f"suite key {key!r}: want a value, [lo, hi], {{log: [lo, hi]}} or "
                     f"{{choice: [...]}}, got {spec!r}")


def suite_scenes(name: str, *, n: int, seed: int, suites: dict | None = None,
                 path: str | Path | None = None) -> tuple[list[Scene], SimConfig]:
    """The scenes of a suite: image ``i`` draws from ``default_rng([seed, i])``.

    Parameters
    ----------
    name : str
        A suite of the suites file.
    n : int
        Number of images.
    seed : int
    suites : dict, optional
        Parsed suites file (default :func:`load_suites` of ``path``).

    Returns
    -------
    scenes : list of Scene
    config : SimConfig
    """
    doc = suites if suites is not None else load_suites(path)
    where = path or DEFAULT_SUITES
    if name not in doc["suites"]:
        raise InputError(where, f"no suite {name!r} (have {', '.join(sorted(doc['suites']))})")
    suite = doc["suites"][name] or {}
    cfg = SimConfig.from_dict(suite.get("config", {}) or {}, path=where)
    spec = dict(suite.get("scene", {}) or {})
    regions = doc.get("regions", {})
    scenes = []
    for i in range(int(n)):
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, i, 7])
        region = _draw(spec.get("region", "anywhere"), rng, "region", where)
        if region == "anywhere":
            lat = math.degrees(math.asin(rng.uniform(-1, 1)))
            lon = float(rng.uniform(-180, 180))
        else:
            if region not in regions:
                raise InputError(where, f"suite {name!r}: unknown region {region!r}")
            boxes = regions[region]
            lat0, lat1, lon0, lon1 = boxes[int(rng.integers(len(boxes)))]
            s0, s1 = math.sin(math.radians(lat0)), math.sin(math.radians(lat1))
            lat = math.degrees(math.asin(rng.uniform(s0, s1)))
            lon = float(wrap_lon_deg(rng.uniform(lon0, lon1)))
        gsd_m = _draw(spec.get("gsd_m", 100.0), rng, "gsd_m", where)
        alt = spec.get("alt_km")
        alt_km = float(_draw(alt, rng, "alt_km", where)) if alt is not None else \
            altitude_for_gsd(float(gsd_m) / 1000.0, cfg)
        values = {k: float(_draw(spec.get(k, getattr(Scene, k)), rng, k, where))
                  for k in ("off_nadir_deg", "look_azimuth_deg", "roll_deg",
                            "sun_elevation_deg", "sun_azimuth_deg")}
        scenes.append(Scene(lat_deg=round(lat, 6), lon_deg=round(lon, 6), alt_km=round(alt_km, 6),
                            seed=int(rng.integers(2**31)), image_id=f"{name}-{seed}-{i:04d}",
                            **{k: round(v, 6) for k, v in values.items()}))
    return scenes, cfg


def render_suite(name: str, *, n: int, seed: int, out: str | Path,
                 path: str | Path | None = None, overrides: dict | None = None,
                 progress=None) -> list[dict]:
    """Render a suite into ``out`` and write ``out/index.json``; returns the index rows."""
    scenes, cfg = suite_scenes(name, n=n, seed=seed, path=path)
    if overrides:
        cfg = SimConfig.from_dict({**asdict(cfg), **overrides}, path=path)
    out = Path(out)
    rows = []
    it = progress(scenes) if progress else scenes
    for scene in it:
        r = render_scene(scene, cfg)
        paths = write_rendering(r, out)
        rows.append({"image_id": scene.image_id, "image": paths["image"].name,
                     "lat_deg": scene.lat_deg, "lon_deg": scene.lon_deg,
                     "alt_km": scene.alt_km, "off_nadir_deg": scene.off_nadir_deg,
                     "sun_elevation_deg": scene.sun_elevation_deg,
                     "gsd_km": r.truth["gsd_km"]["centre"],
                     "n_visible_craters": sum(c["visible"] for c in r.craters)})
    (out / "index.json").write_bytes(_json_bytes({"suite": name, "seed": seed, "n": n,
                                                  "fingerprint": simulator_fingerprint(path),
                                                  "images": rows}))
    return rows


# ----------------------------------------------------------------------------- checks
def rim_locus_offsets(r: Rendering, *, min_diameter_px: float = 12.0,
                      min_rim_visible: float = 0.95) -> list[dict]:
    """Compare each visible crater's truth ellipse with the rim as the renderer drew it.

    The ray-cast range image gives the surface point seen in every pixel; the rendered rim is
    the contour where that point lies half a diameter from the crater centre (skimage
    ``find_contours`` at the level 1 of the normalised distance), fitted with an ellipse.
    This follows the pixels' rays (``unproject``) and the heightfield, independently of the
    truth's ``project``; a disagreement means the truth does not describe the image.

    Only craters with at least ``min_rim_visible`` of their rim in view (inside the image,
    not hidden by terrain) are compared: a cut locus fits a biased ellipse.

    Returns
    -------
    list of dict
        ``catalogue_id, diameter_px, du_px, dv_px, da_px`` (fitted minus truth ellipse).
    """
    from skimage.measure import find_contours

    if r.range_km is None:
        raise ValueError("the rendering has no range image")
    H, W = r.range_km.shape
    uu, vv = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    o, d = rays_world(r.camera, r.pose, np.stack([uu.ravel(), vv.ravel()], -1))
    X = o + r.range_km.reshape(-1, 1).astype(float) * d
    U = (X / np.linalg.norm(X, axis=1, keepdims=True)).reshape(H, W, 3)
    out = []
    for c in r.craters:
        if (not c["visible"] or c["diameter_px"] < min_diameter_px
                or c["rim_visible_fraction"] < min_rim_visible):
            continue
        cen = latlon_to_xyz(c["lat_deg"], c["lon_deg"], radius_km=1.0)
        half = 0.5 * c["diameter_km"]
        reach = int(c["a_px"] * 1.6) + 3
        u0, v0 = int(c["ellipse_u_px"]), int(c["ellipse_v_px"])
        r0, r1 = max(v0 - reach, 0), min(v0 + reach, H)
        c0, c1 = max(u0 - reach, 0), min(u0 + reach, W)
        sub = U[r0:r1, c0:c1]
        chord = np.linalg.norm(sub - cen, axis=-1)
        rn = 2.0 * R_MOON_KM * np.arcsin(np.minimum(0.5 * chord, 1.0)) / half
        rn = np.where(np.isfinite(rn), rn, 10.0)
        contours = find_contours(rn, 1.0)
        if not contours:
            continue
        best = max(contours, key=len)
        if len(best) < 12:
            continue
        uv = np.stack([best[:, 1] + c0 + 0.5, best[:, 0] + r0 + 0.5], -1)
        model = EllipseModel.from_estimate(uv)
        if not model:
            continue
        a = float(max(model.axis_lengths))
        out.append({"catalogue_id": c["catalogue_id"], "diameter_px": c["diameter_px"],
                    "du_px": float(model.center[0] - c["ellipse_u_px"]),
                    "dv_px": float(model.center[1] - c["ellipse_v_px"]),
                    "da_px": a - c["a_px"]})
    return out
