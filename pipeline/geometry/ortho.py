"""Orthorectification of a fixed image onto the DEM: a GeoTIFF in a lunar equirectangular CRS.

What ISIS's ``cam2map`` or ASP's ``mapproject`` make from a camera and a DEM, for the fix's
camera: every cell of a map grid is a ground point (its latitude and longitude, the DEM's
height there), projected through the image's own camera model at the fix's pose and sampled
from the raw image (bilinear). The map projection is the spherical equirectangular one of
the Moon sphere ``R_MOON_KM`` (PROJ ``eqc``, ``+R`` in metres), centred on the footprint:
``x = R (lon - lon0) cos(lat_ts)``, ``y = R lat`` (radians), metres. Occlusion by relief is not
modelled (orbital views look down at angles the relief does not hide at these scales).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.camera import Pose, footprint, project_world
from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz, wrap_lon_deg

__all__ = ["MapGrid", "map_grid_for", "orthorectify", "proj4_of", "crs_of", "overlap_shift"]


@dataclass(frozen=True)
class MapGrid:
    """An equirectangular map grid: centre longitude and true-scale latitude (deg), the
    top-left corner (m) and cell size (m), and its shape (rows, cols)."""

    lon0_deg: float
    lat_ts_deg: float
    x0_m: float
    y0_m: float
    cell_m: float
    shape: tuple[int, int]

    def latlon(self, rows, cols) -> tuple[np.ndarray, np.ndarray]:
        """Latitude and longitude (deg) of cell centres ``(rows, cols)`` (broadcast)."""
        x = self.x0_m + (np.asarray(cols, float) + 0.5) * self.cell_m
        y = self.y0_m - (np.asarray(rows, float) + 0.5) * self.cell_m
        r = R_MOON_KM * 1000.0
        lat = np.degrees(y / r)
        lon = wrap_lon_deg(self.lon0_deg + np.degrees(x / (r * np.cos(np.radians(
            self.lat_ts_deg)))))
        return tuple(np.broadcast_arrays(lat, lon))

    @property
    def transform(self) -> tuple[float, float, float, float, float, float]:
        """GDAL geotransform order for ``rasterio.Affine``: (a, b, c, d, e, f)."""
        return (self.cell_m, 0.0, self.x0_m, 0.0, -self.cell_m, self.y0_m)


def proj4_of(grid: MapGrid) -> str:
    """The PROJ string of the grid's CRS."""
    return (f"+proj=eqc +lat_ts={grid.lat_ts_deg!r} +lat_0=0 +lon_0={grid.lon0_deg!r} "
            f"+x_0=0 +y_0=0 +R={R_MOON_KM * 1000.0!r} +units=m +no_defs")


def crs_of(grid: MapGrid):
    """The grid's CRS (``rasterio.crs.CRS``): the IAU 2015 lunar sphere's equirectangular
    projection (``IAU_2015:30110``, clon = 0) re-centred on the grid, so GIS tools name the
    body; the bare PROJ sphere when the PROJ database has no IAU codes."""
    from rasterio.crs import CRS
    from rasterio.errors import CRSError

    try:
        wkt = CRS.from_string("IAU_2015:30110").to_wkt()
    except CRSError:  # pragma: no cover - PROJ databases before 8.2
        return CRS.from_proj4(proj4_of(grid))
    name = (f"Moon (2015) - Sphere / Ocentric / Equirectangular, clon = {grid.lon0_deg:.6f}, "
            f"lat_ts = {grid.lat_ts_deg:.6f}")
    wkt = wkt.replace('PARAMETER["standard_parallel_1",0]',
                      f'PARAMETER["standard_parallel_1",{grid.lat_ts_deg!r}]')
    wkt = wkt.replace('PARAMETER["central_meridian",0]',
                      f'PARAMETER["central_meridian",{grid.lon0_deg!r}]')
    wkt = wkt.replace(',AUTHORITY["IAU","30110"]]', "]")
    wkt = wkt.replace('PROJCS["Moon (2015) - Sphere / Ocentric / Equirectangular, clon = 0"',
                      f'PROJCS["{name}"')
    return CRS.from_wkt(wkt)


def map_grid_for(camera, pose: Pose, *, cell_m: float, margin: float = 0.02) -> MapGrid:
    """The grid that covers an image's footprint (on the sphere) at ``cell_m`` per cell.

    Parameters
    ----------
    camera : FrameCamera or ApolloMetricCamera
    pose : Pose
    cell_m : float
        Cell size, m (e.g. the image's GSD).
    margin : float, optional
        Fraction of the footprint's extent added on each side.

    Raises
    ------
    ValueError
        When the footprint crosses a pole or the limb is in view, or ``cell_m`` is not
        positive.
    """
    if not cell_m > 0:
        raise ValueError(f"cell_m must be positive, got {cell_m}")
    latlon, _ = footprint(camera, pose, n_edge=16)
    n_border = 4 * 16
    if len(latlon) < n_border or np.any(np.abs(latlon[:, 0]) > 85.0):
        raise ValueError("the footprint reaches the limb or a pole: no equirectangular ortho")
    lat0 = float(np.mean(latlon[:, 0]))
    # the centre longitude: the mean direction, so a footprint across 180 E stays together
    lon0 = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(latlon[:, 1]))))))
    r = R_MOON_KM * 1000.0
    x = r * np.radians(wrap_lon_deg(latlon[:, 1] - lon0)) * np.cos(np.radians(lat0))
    y = r * np.radians(latlon[:, 0])
    pad_x, pad_y = margin * np.ptp(x), margin * np.ptp(y)
    x0 = np.floor((x.min() - pad_x) / cell_m) * cell_m
    y0 = np.ceil((y.max() + pad_y) / cell_m) * cell_m
    cols = int(np.ceil((x.max() + pad_x - x0) / cell_m))
    rows = int(np.ceil((y0 - (y.min() - pad_y)) / cell_m))
    return MapGrid(lon0, lat0, float(x0), float(y0), float(cell_m), (rows, cols))


def orthorectify(image: np.ndarray, camera, pose: Pose, grid: MapGrid, *, height_km=None,
                 block_rows: int = 256) -> np.ndarray:
    """Sample ``image`` onto ``grid``: each cell's ground point through the camera.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The raw image (the pixels the camera model describes); NaN where invalid.
    camera : FrameCamera or ApolloMetricCamera
    pose : Pose
        The fix's pose.
    grid : MapGrid
    height_km : callable, optional
        ``height_km(lat_deg, lon_deg) -> km`` above the reference sphere (e.g.
        :meth:`pipeline.geometry.dem.Dem.height_km`); the sphere itself when None. NaN heights give
        NaN cells.
    block_rows : int, optional
        Rows computed at once (memory).

    Returns
    -------
    ndarray, float32, shape ``grid.shape``
        NaN outside the image and behind the camera.
    """
    from scipy.ndimage import map_coordinates

    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must be (H, W), got shape {img.shape}")
    rows, cols = grid.shape
    out = np.full((rows, cols), np.nan, dtype=np.float32)
    cc = np.arange(cols)
    for r0 in range(0, rows, block_rows):
        rr = np.arange(r0, min(rows, r0 + block_rows))
        lat, lon = grid.latlon(rr[:, None], cc[None, :])
        h = np.zeros_like(lat) if height_km is None else np.asarray(height_km(lat, lon), float)
        X = latlon_to_xyz(lat.ravel(), lon.ravel(), h.ravel())
        uv, front = project_world(camera, pose, X)
        uv = np.where(front[:, None] & np.all(np.isfinite(uv), axis=1)[:, None], uv, -1e6)
        # bilinear at (row, col) = (v, u) - 0.5: this project's pixel centres are at +0.5;
        # NaN beyond the outermost pixel centres
        vals = map_coordinates(img, [uv[:, 1] - 0.5, uv[:, 0] - 0.5], order=1,
                               mode="constant", cval=np.nan)
        out[rr[0]:rr[-1] + 1] = vals.reshape(lat.shape)
    return out


def overlap_shift(a: np.ndarray, b: np.ndarray, *, band_cells=(1.0, 8.0),
                  margin_cells: int = 20) -> tuple[float, float, float]:
    """How far ortho ``b`` lies from ortho ``a`` (same grid) in their overlap.

    Phase correlation (OpenCV ``phaseCorrelate``, Hanning window) of the two band-passed
    images (:func:`pipeline.evaluate.mosaic_registration.band_pass`, ``band_cells``) over the
    largest box of cells that are finite in both, ``margin_cells`` from the overlap's edge.

    Parameters
    ----------
    a, b : ndarray, shape (rows, cols)
        Orthos on one grid, NaN outside their images.

    Returns
    -------
    dx, dy : float
        Shift of ``b`` against ``a``, cells (columns, rows).
    response : float
        The correlation peak: about 1 for a clean one, near 0 when there is none.
    """
    import cv2

    if np.shape(a) != np.shape(b) or np.ndim(a) != 2:
        raise ValueError(f"a and b must be (rows, cols) of one grid, got {np.shape(a)}, "
                         f"{np.shape(b)}")
    both = np.isfinite(a) & np.isfinite(b)
    k = 2 * margin_cells + 1
    ys, xs = np.nonzero(cv2.erode(both.astype(np.uint8), np.ones((k, k), np.uint8)))
    if len(ys) < 4:
        raise ValueError("the orthos do not overlap")
    box = (slice(ys.min(), ys.max()), slice(xs.min(), xs.max()))
    fa, fb = (band_pass(np.where(both, x, 0.0)[box], sigma_lo_px=band_cells[0],
                        sigma_hi_px=band_cells[1]).astype(np.float64) for x in (a, b))
    win = cv2.createHanningWindow(fa.shape[::-1], cv2.CV_64F)
    (dx, dy), resp = cv2.phaseCorrelate(fa, fb, win)
    return float(dx), float(dy), float(resp)


def band_pass(image, *, sigma_lo_px: float, sigma_hi_px: float) -> np.ndarray:
    """Difference of Gaussians: keeps structure between two scales.

    Parameters
    ----------
    image : array_like, shape (H, W)
        Grey image; NaN is read as 0.
    sigma_lo_px, sigma_hi_px : float
        Gaussian sigmas, px (``0 <= sigma_lo_px < sigma_hi_px``); ``sigma_lo_px = 0`` keeps the
        finest scale.

    Returns
    -------
    ndarray of float32, shape (H, W)
    """
    import cv2

    a = np.nan_to_num(np.asarray(image, np.float32))
    if a.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {a.shape}")
    if not 0 <= sigma_lo_px < sigma_hi_px:
        raise ValueError(f"need 0 <= sigma_lo_px < sigma_hi_px, got {sigma_lo_px}, {sigma_hi_px}")
    lo = cv2.GaussianBlur(a, (0, 0), sigma_lo_px) if sigma_lo_px > 0 else a
    return (lo - cv2.GaussianBlur(a, (0, 0), sigma_hi_px)).astype(np.float32)
