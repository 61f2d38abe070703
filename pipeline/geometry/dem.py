"""Lunar digital elevation models: read through rasterio, sample by bilinear interpolation.

:func:`open_dem` reads any single-band lunar raster that GDAL understands (PDS3 ``.LBL``/``.IMG``
such as LOLA ``LDEM_4``, GeoTIFF, ISIS3 ``.cub`` height or radius cubes such as GLD100 and
ULCN2005) and returns a :class:`Dem` whose :meth:`Dem.height_km` gives heights in km above the
reference sphere (``R_MOON_KM``) at planetocentric latitudes and east longitudes.

Georeferencing is taken from the raster's own CRS and geotransform, never assumed: an
equirectangular grid with ``central_meridian = 180`` (as GDAL reports LDEM_4 and ULCN2005) has
its first column at 0 deg E, one with ``central_meridian = 0`` (GLD100) at 0 deg E too, a
geographic GeoTIFF at its ``transform.c``. Three geometries are handled:

``"cylindrical"``
    geographic (lat/lon) or equirectangular (``eqc``) grids, computed in closed form, with the
    longitude seam of global grids interpolated across (the last column to the first).
``"polar"``
    polar stereographic on the sphere (``stere`` with ``lat_0 = +-90``), closed form.
``"projected"``
    any other projection, through :func:`rasterio.warp.transform` (PROJ).

See ``docs/selenography.md`` for the conventions and the numbers measured on the real DEMs.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio
import rasterio.errors
import rasterio.warp
from affine import Affine
from rasterio.crs import CRS

from pipeline.core.errors import InputError
from pipeline.geometry.selenography import R_MOON_KM, wrap_lon_deg

__all__ = ["Dem", "open_dem", "lunar_geographic_crs", "file_digest"]

#: Lunar body radius range (m) a DEM's CRS must have to be accepted as lunar.
_LUNAR_RADIUS_RANGE_M = (1.70e6, 1.80e6)
#: Pixel values (after scale/offset, in m) above this median are radii, not heights.
_RADIUS_THRESHOLD_M = 1.0e6


def lunar_geographic_crs() -> CRS:
    """The IAU 2015 lunar geographic CRS (sphere ``R_MOON_KM``, planetocentric, east-positive).

    Returns
    -------
    rasterio.crs.CRS
        ``IAU_2015:30100`` (GDAL >= 3.5 ships the IAU_2015 authority); if the local PROJ
        database lacks it, the equivalent ``+proj=longlat`` on the sphere ``R_MOON_KM``.
    """
    try:
        return CRS.from_string("IAU_2015:30100")
    except rasterio.errors.CRSError:  # pragma: no cover - older PROJ databases
        return CRS.from_proj4(f"+proj=longlat +R={R_MOON_KM * 1000.0:.0f} +no_defs")


def file_digest(paths) -> str:
    """SHA-256 of one file, or of several files (e.g. a PDS3 label and its image).

    Parameters
    ----------
    paths : path-like or sequence of path-like
        The file(s).

    Returns
    -------
    str
        Hex digest. For one file, the SHA-256 of its bytes; for several, the SHA-256 of the
        lines ``"<file name> <sha256 of its bytes>\\n"`` sorted by file name.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    digests = []
    for p in paths:
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        digests.append((Path(p).name, h.hexdigest()))
    if len(digests) == 1:
        return digests[0][1]
    lines = "".join(f"{name} {hexd}\n" for name, hexd in sorted(digests))
    return hashlib.sha256(lines.encode()).hexdigest()


@dataclass(eq=False)
class Dem:
    """A lunar DEM in memory, sampled by bilinear interpolation between cell centres.

    Build one with :func:`open_dem`. Heights are km above the :data:`R_MOON_KM` sphere
    (radius rasters are converted at opening).

    Attributes
    ----------
    path : Path
        The file that was opened.
    digest : str
        SHA-256 of the data file(s) (see :func:`file_digest`); runners record it in manifests.
    crs : rasterio.crs.CRS
        The raster's own lunar CRS (geographic, equirectangular, polar stereographic ...).
    files : tuple of Path
        Every file of the dataset (label and image for PDS3).
    values : str
        ``"height"`` or ``"radius"``: what the pixel values were.
    geometry : str
        ``"cylindrical"``, ``"polar"`` or ``"projected"`` (see the module docstring).
    heights_km : ndarray, shape (H, W), float32
        The grid, km above the sphere, NaN where nodata.
    transform : affine.Affine
        Pixel (col, row) of the top-left corner to CRS coordinates (GDAL's geotransform).
    """

    path: Path
    digest: str
    crs: CRS
    files: tuple
    values: str
    geometry: str
    heights_km: np.ndarray = field(repr=False)
    transform: Affine = field(repr=False)
    _params: dict = field(repr=False, default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W), rows and columns of the grid."""
        return self.heights_km.shape

    @property
    def height_range_km(self) -> tuple[float, float]:
        """(lowest, highest) valid height of the grid, km above the sphere."""
        return float(np.nanmin(self.heights_km)), float(np.nanmax(self.heights_km))

    @property
    def pixel_size_km(self) -> float:
        """Nominal cell size, km: the latitude step on the sphere for a cylindrical grid
        (the longitude step shrinks with cos(lat)), the projected pixel size otherwise."""
        if self.geometry == "cylindrical":
            return float(abs(self._params["dlat"]) * np.pi / 180.0 * R_MOON_KM)
        unit_m = self.crs.linear_units_factor[1] if self.crs.is_projected else 1.0
        return float(abs(self.transform.a) * unit_m / 1000.0)

    # ------------------------------------------------------------------ sampling
    def height_km(self, lat_deg, lon_deg) -> np.ndarray:
        """Height above the reference sphere at planetocentric latitude/east longitude.

        Bilinear interpolation between the four nearest cell centres. Between the last
        column and the first of a global grid the seam is interpolated across (longitude
        wraps). Within half a pixel of the raster's outer edge the edge cells are used;
        outside the raster's footprint, or where any of the four cells is nodata, the result
        is NaN.

        Parameters
        ----------
        lat_deg : array_like
            Planetocentric latitude, degrees in [-90, 90] (NaN allowed, gives NaN).
        lon_deg : array_like
            East longitude, degrees, any range (0..360 or -180..180).

        Returns
        -------
        ndarray, float64
            Heights in km, shape of ``lat_deg`` and ``lon_deg`` broadcast together.

        Raises
        ------
        ValueError
            If a latitude is outside [-90, 90] or the inputs do not broadcast.
        """
        lat, lon = np.broadcast_arrays(
            np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
        )
        if np.any(np.abs(lat) > 90.0):
            raise ValueError("lat_deg must lie in [-90, 90]")
        shape = lat.shape
        lat = lat.ravel()
        lon = lon.ravel()
        if self.geometry == "cylindrical":
            out = self._sample_cylindrical(lat, lon)
        else:
            x, y = self._project(lat, lon)
            inv = ~self.transform
            col = inv.a * x + inv.b * y + inv.c - 0.5
            row = inv.d * x + inv.e * y + inv.f - 0.5
            out = self._bilinear(row, col)
        return out.reshape(shape)

    def _project(self, lat: np.ndarray, lon: np.ndarray):
        """Latitude/longitude (deg) to the raster's CRS coordinates."""
        p = self._params
        if self.geometry == "polar":
            phi = np.radians(lat)
            dlam = np.radians(lon - p["lon_0"])
            with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
                if p["north"]:
                    rho = 2.0 * p["R"] * p["k0"] * np.tan(np.pi / 4 - phi / 2)
                    x = rho * np.sin(dlam)
                    y = -rho * np.cos(dlam)
                else:
                    rho = 2.0 * p["R"] * p["k0"] * np.tan(np.pi / 4 + phi / 2)
                    x = rho * np.sin(dlam)
                    y = rho * np.cos(dlam)
            return x + p["x_0"], y + p["y_0"]
        ok = np.isfinite(lat) & np.isfinite(lon)
        x = np.full(lat.shape, np.nan)
        y = np.full(lat.shape, np.nan)
        if ok.any():
            xs, ys = rasterio.warp.transform(
                lunar_geographic_crs(), self.crs, wrap_lon_deg(lon[ok]), lat[ok]
            )
            x[ok], y[ok] = xs, ys
        return x, y

    def _sample_cylindrical(self, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        """Fractional (row, col) on a lat/lon grid, with the seam of global grids."""
        p = self._params
        n_cols = self.shape[1]
        row = (lat - p["lat_top"]) / p["dlat"] - 0.5
        lonw = np.mod(lon - p["lon_left"], 360.0)  # degrees east of the left edge
        col = lonw / p["dlon"] - 0.5
        if not p["global"]:
            return self._bilinear(row, col)
        period = p["period_px"]
        # the first half pixel may also be reached from the right end when the grid overlaps
        alt = col + period
        use_alt = (col < 0) & (alt <= n_cols - 1)
        col = np.where(use_alt, alt, col)
        seam_pos = np.where(col < 0, col + period, col)
        seam = np.isfinite(col) & (seam_pos > n_cols - 1)
        out = self._bilinear(row, np.where(seam, n_cols - 1, col))
        if seam.any():
            t = (seam_pos[seam] - (n_cols - 1)) / (period - (n_cols - 1))
            r0, tr, ok = self._rows(row[seam])
            z = self.heights_km
            left = (1 - tr) * z[r0, n_cols - 1] + tr * z[r0 + 1, n_cols - 1]
            right = (1 - tr) * z[r0, 0] + tr * z[r0 + 1, 0]
            out[seam] = np.where(ok, (1 - t) * left + t * right, np.nan)
        return out

    def _rows(self, row: np.ndarray):
        """Lower row index, fraction and validity for fractional rows (edge half pixel kept)."""
        n = self.shape[0]
        ok = np.isfinite(row) & (row >= -0.5) & (row <= n - 0.5)
        r = np.clip(np.where(ok, row, 0.0), 0.0, n - 1.0)
        r0 = np.minimum(np.floor(r).astype(np.intp), n - 2)
        return r0, r - r0, ok

    def _bilinear(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """Bilinear interpolation at fractional cell-centre coordinates (0 = first centre)."""
        n_cols = self.shape[1]
        r0, tr, ok_r = self._rows(row)
        ok_c = np.isfinite(col) & (col >= -0.5) & (col <= n_cols - 0.5)
        c = np.clip(np.where(ok_c, col, 0.0), 0.0, n_cols - 1.0)
        c0 = np.minimum(np.floor(c).astype(np.intp), n_cols - 2)
        tc = c - c0
        z = self.heights_km
        top = (1 - tc) * z[r0, c0] + tc * z[r0, c0 + 1]
        bottom = (1 - tc) * z[r0 + 1, c0] + tc * z[r0 + 1, c0 + 1]
        out = (1 - tr) * top + tr * bottom
        return np.where(ok_r & ok_c, out, np.nan)

    # ------------------------------------------------------------------ grid
    def grid(self):
        """Cell centres and heights, for fits (e.g. a centre-of-figure offset).

        Returns
        -------
        lat_deg : ndarray
            (H,) for a cylindrical grid (top row first), else (H, W).
        lon_deg : ndarray
            (W,) east longitudes in [-180, 180) for a cylindrical grid; a global grid is
            rolled so that they increase from the column nearest -180. (H, W) otherwise.
        height_km : ndarray, shape (H, W), float64
            Heights above the reference sphere, NaN where nodata (a copy).
        """
        n_rows, n_cols = self.shape
        if self.geometry == "cylindrical":
            p = self._params
            lat = p["lat_top"] + (np.arange(n_rows) + 0.5) * p["dlat"]
            lon = wrap_lon_deg(p["lon_left"] + (np.arange(n_cols) + 0.5) * p["dlon"])
            z = self.heights_km.astype(float)
            shift = int(np.argmin(lon))
            if shift:
                lon = np.roll(lon, -shift)
                z = np.roll(z, -shift, axis=1)
            return lat, lon, z
        cols, rows = np.meshgrid(np.arange(n_cols) + 0.5, np.arange(n_rows) + 0.5)
        t = self.transform
        x = t.a * cols + t.b * rows + t.c
        y = t.d * cols + t.e * rows + t.f
        lat, lon = self._unproject(x, y)
        return lat, lon, self.heights_km.astype(float)

    def _unproject(self, x: np.ndarray, y: np.ndarray):
        """CRS coordinates to latitude/longitude (deg), for :meth:`grid`."""
        p = self._params
        if self.geometry == "polar":
            xs = x - p["x_0"]
            ys = y - p["y_0"]
            rho = np.hypot(xs, ys)
            c = 2.0 * np.arctan(rho / (2.0 * p["R"] * p["k0"]))
            if p["north"]:
                lat = 90.0 - np.degrees(c)
                lon = p["lon_0"] + np.degrees(np.arctan2(xs, -ys))
            else:
                lat = np.degrees(c) - 90.0
                lon = p["lon_0"] + np.degrees(np.arctan2(xs, ys))
            return lat, wrap_lon_deg(lon)
        lon, lat = rasterio.warp.transform(self.crs, lunar_geographic_crs(), x.ravel(), y.ravel())
        return np.reshape(lat, x.shape), wrap_lon_deg(np.reshape(lon, x.shape))


# ---------------------------------------------------------------------- opening
def _resolve_path(path: Path) -> Path:
    """The file GDAL should open: a PDS3 ``.IMG`` with a detached label opens by its label."""
    if path.suffix.lower() == ".img":
        for suffix in (".LBL", ".lbl"):
            label = path.with_suffix(suffix)
            if label.is_file():
                return label
    return path


def _snap(edge: float, step: float, n: int, full: float):
    """Snap a grid that spans ``full`` degrees to 1/1000 pixel onto exact steps and edges.

    Labels round their pixel size (LDEM_4: MAP_SCALE 7580.84 m for 0.25 deg = 7580.8398 m,
    which GDAL turns into a 0.85 m drift across the map); a grid spanning exactly 360 (180)
    degrees up to that rounding gets ``step = +-full / n`` and an edge on a half-step multiple.
    """
    if abs(n * abs(step) - full) >= 1e-3 * abs(step):
        return edge, step
    exact = np.copysign(full / n, step)
    half = abs(exact) / 2.0
    snapped = round(edge / half) * half
    return (snapped if abs(snapped - edge) < 1e-3 * abs(exact) else edge), exact


def _crs_params(crs: CRS, transform: Affine, shape, path: Path):
    """Classify the geometry and derive the closed-form parameters."""
    d = crs.to_dict()
    proj = d.get("proj")
    radius_m = d.get("R", d.get("a"))
    lo_m, hi_m = _LUNAR_RADIUS_RANGE_M
    if radius_m is None or not lo_m <= float(radius_m) <= hi_m:
        raise InputError(path, f"CRS is not lunar (body radius {radius_m} m): {crs.to_string()}")
    if d.get("b") not in (None, radius_m) or d.get("rf") not in (None, 0):
        raise InputError(path, "only spherical lunar CRSs are supported")
    radius_m = float(radius_m)
    if transform.b != 0 or transform.d != 0:
        raise InputError(path, "rotated geotransforms are not supported")
    n_rows, n_cols = shape
    if proj in ("longlat", "latlong", "eqc"):
        if proj == "eqc":
            deg_per_m = 180.0 / (np.pi * radius_m)
            lat_ts = np.radians(float(d.get("lat_ts", 0.0)))
            kx = deg_per_m / np.cos(lat_ts)
            x_0, y_0 = float(d.get("x_0", 0.0)), float(d.get("y_0", 0.0))
            lon_left = float(d.get("lon_0", 0.0)) + (transform.c - x_0) * kx
            dlon = transform.a * kx
            lat_top = float(d.get("lat_0", 0.0)) + (transform.f - y_0) * deg_per_m
            dlat = transform.e * deg_per_m
        else:
            lon_left, dlon = transform.c, transform.a
            lat_top, dlat = transform.f, transform.e
        lon_left, dlon = _snap(lon_left, dlon, n_cols, 360.0)
        lat_top, dlat = _snap(lat_top, dlat, n_rows, 180.0)
        span = n_cols * abs(dlon)
        params = {
            "lon_left": float(lon_left),
            "dlon": float(dlon),
            "lat_top": float(lat_top),
            "dlat": float(dlat),
            "global": bool(span >= 360.0 - 1e-6 * abs(dlon)),
            "period_px": float(360.0 / abs(dlon)),
        }
        return "cylindrical", params
    if proj == "stere" and abs(abs(float(d.get("lat_0", 0.0))) - 90.0) < 1e-9:
        if "k" in d or "k_0" in d:
            k0 = float(d.get("k", d.get("k_0")))
        elif "lat_ts" in d:
            k0 = (1.0 + np.sin(np.radians(abs(float(d["lat_ts"]))))) / 2.0
        else:
            k0 = 1.0
        params = {
            "north": float(d["lat_0"]) > 0,
            "R": radius_m,
            "k0": k0,
            "lon_0": float(d.get("lon_0", 0.0)),
            "x_0": float(d.get("x_0", 0.0)),
            "y_0": float(d.get("y_0", 0.0)),
        }
        return "polar", params
    return "projected", {}


def check_dem(path) -> None:
    """What :func:`open_dem` can refuse without reading a pixel: the file missing, a header
    GDAL cannot read, no coordinate reference system or not a spherical lunar one, a rotated
    geotransform, fewer than 2 x 2 pixels.

    Parameters
    ----------
    path : path-like
        As for :func:`open_dem`.

    Raises
    ------
    InputError
        Naming the file and the problem.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "DEM file not found")
    try:
        with rasterio.open(_resolve_path(path)) as ds:
            crs, shape, transform = ds.crs, (ds.height, ds.width), ds.transform
    except rasterio.errors.RasterioError as exc:
        raise InputError(path, f"not a readable raster ({exc})") from None
    if crs is None:
        raise InputError(path, "raster has no coordinate reference system")
    if min(shape) < 2:
        raise InputError(path, f"DEM too small ({shape[0]} x {shape[1]} pixels)")
    _crs_params(crs, transform, shape, path)


def open_dem(path, *, kind: str = "auto") -> Dem:
    """Open a lunar DEM (PDS3 label, GeoTIFF, ISIS3 cube, any GDAL raster with a lunar CRS).

    Parameters
    ----------
    path : path-like
        The raster; for PDS3 either the ``.LBL`` or the ``.IMG`` beside it.
    kind : {"auto", "height", "radius"}, optional
        What the pixel values (after the raster's scale and offset, in metres, or km where
        the band's unit says so) are: heights above the reference sphere, or radii from the
        Moon's centre (converted to heights). ``"auto"``: radii if their median exceeds
        1000 km, else heights.

    Returns
    -------
    Dem

    Raises
    ------
    InputError
        If the file is missing or unreadable, has no lunar CRS, has a rotated geotransform,
        is smaller than 2 x 2 pixels or holds no valid value.
    """
    if kind not in ("auto", "height", "radius"):
        raise ValueError(f"kind must be 'auto', 'height' or 'radius', got {kind!r}")
    path = Path(path)
    check_dem(path)
    source = _resolve_path(path)
    try:
        with rasterio.open(source) as ds:
            band = ds.read(1, masked=True)
            scale = ds.scales[0] if ds.scales[0] is not None else 1.0
            offset = ds.offsets[0] if ds.offsets[0] is not None else 0.0
            unit = (ds.units[0] or "").strip().lower()
            crs = ds.crs
            transform = ds.transform
            files = tuple(Path(f) for f in (ds.files or [source]))
    except rasterio.errors.RasterioError as exc:
        raise InputError(path, f"not a readable raster ({exc})") from None
    values = np.ma.filled(band.astype(np.float64) * scale + offset, np.nan)
    values[~np.isfinite(values)] = np.nan
    if np.isnan(values).all():
        raise InputError(path, "DEM holds no valid value (all nodata)")
    to_m = 1000.0 if unit in ("km", "kilometer", "kilometre", "kilometers", "kilometres") else 1.0
    values *= to_m
    if kind == "auto":
        kind = "radius" if np.nanmedian(values) > _RADIUS_THRESHOLD_M else "height"
    heights_km = values / 1000.0 - (R_MOON_KM if kind == "radius" else 0.0)
    geometry, params = _crs_params(crs, transform, heights_km.shape, path)
    if geometry == "cylindrical" and params["dlon"] < 0:  # columns run westwards: flip them
        heights_km = heights_km[:, ::-1]
        params["lon_left"] += heights_km.shape[1] * params["dlon"]
        params["dlon"] = -params["dlon"]
    return Dem(
        path=path,
        digest=file_digest(files),
        crs=crs,
        files=files,
        values=kind,
        geometry=geometry,
        heights_km=np.ascontiguousarray(heights_km, dtype=np.float32),
        transform=transform,
        _params=params,
    )
