"""Renderer core: a local heightfield on the Moon, its shading, cast shadows and ray casting.

The surface is a heightfield over a **gnomonic grid** centred on the footprint: a grid point
``(x, y)`` is the direction ``normalize(c + x e1 + y e2)`` from the Moon's centre (``c`` the
footprint centre, ``e1`` the horizontal direction towards the Sun there, ``e2 = c x e1``), at
the radius ``R + h(x, y)``. Gnomonic coordinates keep great circles straight, hold the whole
curvature of the sphere (views to the limb are right) and make the grid rows run along the
Sun's azimuth, so that cast shadows are a running maximum along each row
(:func:`cast_shadows`), exact for parallel sunlight up to the small drift of the shadow ray
across rows away from the centre line.

The image is then made by casting one ray per pixel (:func:`cast_rays`): a vectorised march
from where the ray enters the shell ``[R + h_min, R + h_max]`` with steps of about one grid
cell along the surface, a regula-falsi refinement of the first crossing, and a bilinear
look-up of the shaded radiance grid at the hit point. Occlusion at oblique views is therefore
exact at the grid's resolution. :func:`apply_sensor` adds the PSF, photon and read noise and
quantises.

All lengths are km, frames ME (see docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from pipeline.correct import photometry
from pipeline.geometry.selenography import R_MOON_KM


def _unit(v):
    v = np.asarray(v)
    if not np.issubdtype(v.dtype, np.floating):
        v = v.astype(float)
    n = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    return v / np.where(n > 0, n, 1.0)


def _vec3(v, name):
    v = np.asarray(v, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"{name} must be a finite non-zero vector of shape (3,), got {v.shape}")
    return v


@dataclass(frozen=True)
class LocalGrid:
    """A gnomonic grid around a point of the Moon.

    Attributes
    ----------
    centre : ndarray, shape (3,)
        Unit vector (ME) of the tangent point.
    e1, e2 : ndarray, shape (3,)
        Unit tangent axes at the centre; ``e1`` points towards the Sun's azimuth.
    x0, y0 : float
        Gnomonic coordinates (tangent-plane distance / R) of the centre of cell [0, 0].
    step : float
        Cell size in gnomonic units (``step * R`` km at the centre); for a grid with
        non-uniform axes, the smallest spacing.
    shape : tuple of int
        (rows, cols); row index follows ``y`` (along ``e2``), column index ``x`` (``e1``).
    xs, ys : ndarray or None
        Increasing cell-centre coordinates of a grid whose spacing varies along its axes
        (finer where the camera is close, coarser far away); None for a uniform grid.
    """

    centre: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    x0: float
    y0: float
    step: float
    shape: tuple
    xs: np.ndarray | None = None
    ys: np.ndarray | None = None

    @property
    def step_km(self) -> float:
        """Smallest cell size at the centre, km."""
        return float(self.step * R_MOON_KM)

    @property
    def uniform(self) -> bool:
        """True when both axes are evenly spaced."""
        return self.xs is None and self.ys is None

    def coords(self):
        """Gnomonic coordinates of the cell centres: ``x`` (cols,), ``y`` (rows,)."""
        ny, nx = self.shape
        x = self.xs if self.xs is not None else self.x0 + self.step * np.arange(nx)
        y = self.ys if self.ys is not None else self.y0 + self.step * np.arange(ny)
        return x, y

    def cell_km(self):
        """Cell sizes along x (cols,) and y (rows,), km at the centre's scale."""
        x, y = self.coords()
        gx = np.gradient(x) if x.size > 1 else np.full(1, self.step)
        gy = np.gradient(y) if y.size > 1 else np.full(1, self.step)
        return gx * R_MOON_KM, gy * R_MOON_KM

    def directions(self, *, dtype=np.float64) -> np.ndarray:
        """Unit vectors (ME) of every cell centre, shape (rows, cols, 3)."""
        x, y = self.coords()
        q = (self.centre[None, None, :] + x[None, :, None] * self.e1[None, None, :]
             + y[:, None, None] * self.e2[None, None, :])
        return _unit(q).astype(dtype)

    def to_gnomonic(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Gnomonic coordinates of ME points (or directions), shape (...,3) -> two (...)."""
        p = np.asarray(points, dtype=float)
        w = p @ self.centre
        w = np.where(w > 0, w, np.nan)
        return (p @ self.e1) / w, (p @ self.e2) / w

    def to_index(self, x, y):
        """Fractional (col, row) of gnomonic coordinates (cell centres at integers).

        Outside a non-uniform grid the index continues linearly with the edge spacing.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        col = (x - self.x0) / self.step if self.xs is None else _axis_index(x, self.xs)
        row = (y - self.y0) / self.step if self.ys is None else _axis_index(y, self.ys)
        return col, row


def _axis_index(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    n = axis.size
    out = np.interp(v, axis, np.arange(n, dtype=float))
    lo = v < axis[0]
    hi = v > axis[-1]
    if lo.any():
        out = np.where(lo, (v - axis[0]) / (axis[1] - axis[0]), out)
    if hi.any():
        out = np.where(hi, n - 1 + (v - axis[-1]) / (axis[-1] - axis[-2]), out)
    return out


def variable_axis(lo: float, hi: float, spacing) -> np.ndarray:
    """Cell centres from ``lo`` to ``hi`` whose spacing follows ``spacing(x)``.

    Parameters
    ----------
    lo, hi : float
        Range to cover (gnomonic units).
    spacing : callable
        ``spacing(x) -> float > 0``, the wanted cell size at x.

    Returns
    -------
    ndarray
        Increasing coordinates, the first at ``lo`` and the last at or beyond ``hi``.
    """
    out = [lo]
    x = lo
    while x < hi:
        x = x + float(spacing(x))
        out.append(x)
    return np.asarray(out)


def make_grid_axes(centre, sun_direction, xs: np.ndarray, ys: np.ndarray) -> LocalGrid:
    """A :class:`LocalGrid` with given (possibly non-uniform) axes; ``e1`` along the Sun."""
    g0 = make_grid(centre, sun_direction, half_extent=(1e-6, 1e-6), step=1e-6)
    xs = np.asarray(xs, dtype=float)
    ys = np.asarray(ys, dtype=float)
    if xs.ndim != 1 or ys.ndim != 1 or xs.size < 2 or ys.size < 2:
        raise ValueError("xs and ys must be 1-D with at least 2 values")
    if np.any(np.diff(xs) <= 0) or np.any(np.diff(ys) <= 0):
        raise ValueError("xs and ys must increase")
    step = float(min(np.diff(xs).min(), np.diff(ys).min()))
    return LocalGrid(g0.centre, g0.e1, g0.e2, float(xs[0]), float(ys[0]), step,
                     (ys.size, xs.size), xs, ys)


def make_grid(centre, sun_direction, *, half_extent: tuple[float, float], step: float,
              offset: tuple[float, float] = (0.0, 0.0)) -> LocalGrid:
    """Build a :class:`LocalGrid` with ``e1`` along the Sun's azimuth at ``centre``.

    Parameters
    ----------
    centre : array_like, shape (3,)
        A point or direction (ME) at the middle of the area.
    sun_direction : array_like, shape (3,)
        Unit vector towards the Sun (ME).
    half_extent : (float, float)
        Half-widths of the grid along ``e1`` and ``e2``, gnomonic units.
    step : float
        Cell size, gnomonic units.
    offset : (float, float), optional
        Gnomonic coordinates of the grid's middle (default the tangent point).

    Returns
    -------
    LocalGrid
    """
    c = _unit(_vec3(centre, "centre"))
    s = _unit(_vec3(sun_direction, "sun_direction"))
    st = s - (s @ c) * c
    if np.linalg.norm(st) < 1e-9:       # Sun at the zenith: any azimuth; take north
        st = np.array([0.0, 0.0, 1.0]) - c[2] * c
        if np.linalg.norm(st) < 1e-9:
            st = np.array([1.0, 0.0, 0.0]) - c[0] * c
    e1 = _unit(st)
    e2 = np.cross(c, e1)
    if step <= 0 or min(half_extent) <= 0:
        raise ValueError("step and half_extent must be positive")
    nx = int(np.ceil(2 * half_extent[0] / step)) + 1
    ny = int(np.ceil(2 * half_extent[1] / step)) + 1
    x0 = offset[0] - 0.5 * (nx - 1) * step
    y0 = offset[1] - 0.5 * (ny - 1) * step
    return LocalGrid(c, e1, e2, float(x0), float(y0), float(step), (ny, nx))


def bilinear(grid_values: np.ndarray, col, row) -> np.ndarray:
    """Bilinear sample of a 2-D array at fractional (col, row); NaN outside.

    Parameters
    ----------
    grid_values : ndarray, shape (H, W)
    col, row : ndarray
        Fractional indices (cell centres at integers), same shape.

    Returns
    -------
    ndarray
        Same shape as ``col``.
    """
    h, w = grid_values.shape
    col = np.asarray(col, dtype=float)
    row = np.asarray(row, dtype=float)
    inside = (col >= 0) & (col <= w - 1) & (row >= 0) & (row <= h - 1)
    c = np.where(inside, col, 0.0)
    r = np.where(inside, row, 0.0)
    c0 = np.minimum(c.astype(np.intp), w - 2)
    r0 = np.minimum(r.astype(np.intp), h - 2)
    fc = c - c0
    fr = r - r0
    flat = grid_values.reshape(-1)
    i00 = r0 * w + c0
    v00 = flat[i00]
    v01 = flat[i00 + 1]
    v10 = flat[i00 + w]
    v11 = flat[i00 + w + 1]
    top = v00 + fc * (v01 - v00)
    bot = v10 + fc * (v11 - v10)
    out = top + fr * (bot - top)
    return np.where(inside, out, np.nan)


def surface_positions(grid: LocalGrid, height_km: np.ndarray, *, dirs=None) -> np.ndarray:
    """ME positions of the heightfield's cells, km, shape (rows, cols, 3).

    ``dirs`` (``grid.directions()``, computed when None) saves recomputing the directions.
    """
    if height_km.shape != grid.shape:
        raise ValueError(f"height_km has shape {height_km.shape}, grid is {grid.shape}")
    dirs = grid.directions() if dirs is None else dirs
    return dirs * (R_MOON_KM + height_km)[..., None]


def surface_normals(positions: np.ndarray) -> np.ndarray:
    """Outward unit normals of a gridded surface, shape (rows, cols, 3).

    Parameters
    ----------
    positions : ndarray, shape (rows, cols, 3)
        ME positions, km, with columns along ``e1`` and rows along ``e2``.
    """
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"positions must have shape (rows, cols, 3), got {positions.shape}")
    d_row, d_col = np.gradient(positions, axis=(0, 1))
    return _unit(np.cross(d_col, d_row))


def cast_shadows(grid: LocalGrid, positions: np.ndarray, sun_direction) -> np.ndarray:
    """Fraction of each cell lit by the Sun (1 lit, 0 in a cast shadow), soft over one cell.

    A cell is in shadow when some cell of its row nearer the Sun rises above the line from the
    cell towards the Sun: with ``b = P . m`` (``m`` the unit vector perpendicular to the Sun
    in the plane of ``c`` and ``e1``), that is a running maximum of ``b`` from the Sun's side.

    Parameters
    ----------
    grid : LocalGrid
        Its ``e1`` must point to the Sun's azimuth (:func:`make_grid`).
    positions : ndarray, shape (rows, cols, 3)
        Surface positions (:func:`surface_positions`).
    sun_direction : array_like, shape (3,)

    Returns
    -------
    ndarray, shape (rows, cols), float
    """
    s = _unit(_vec3(sun_direction, "sun_direction"))
    m = _unit(grid.centre - (grid.centre @ s) * s) if abs(grid.centre @ s) < 1 - 1e-12 else -grid.e1
    b = positions @ m
    sun_max = np.maximum.accumulate(b[:, ::-1], axis=1)[:, ::-1]
    ahead = np.concatenate([sun_max[:, 1:], np.full((b.shape[0], 1), -np.inf)], axis=1)
    sin_el = max(abs(float(grid.centre @ s)), 1e-3)
    soft = np.maximum(grid.cell_km()[0][None, :] * sin_el, 1e-4)
    return np.clip(1.0 - (ahead - b) / soft, 0.0, 1.0)


def shade(grid: LocalGrid, height_km: np.ndarray, albedo: np.ndarray, sun_direction,
          camera_centre_km, *, model: str = "lunar_lambert",
          hapke_params: photometry.HapkeParams | None = None, shadows: bool = True,
          dirs: np.ndarray | None = None):
    """Radiance (I/F) of every cell seen from the camera, with cast shadows.

    Parameters
    ----------
    grid : LocalGrid
    height_km : ndarray, shape (rows, cols)
        Heights above the reference sphere (``R_MOON_KM``), km.
    albedo : ndarray, shape (rows, cols)
        Normal albedo (multiplies the photometric function).
    sun_direction : array_like, shape (3,)
        Towards the Sun, ME.
    camera_centre_km : array_like, shape (3,)
        Camera centre, ME km.
    model : str, optional
        Photometric function (:func:`pipeline.correct.photometry.reflectance`).
    hapke_params : HapkeParams, optional
    shadows : bool, optional
        Cast shadows (self-shadowing by ``cos i < 0`` is always applied).
    dirs : ndarray, shape (rows, cols, 3), optional
        ``grid.directions()`` if already at hand.

    Returns
    -------
    radiance : ndarray, shape (rows, cols), float32
    angles : dict
        ``cos_i``, ``cos_e``, ``phase_deg``, ``lit`` (each (rows, cols)).
    """
    if albedo.shape != grid.shape:
        raise ValueError(f"albedo has shape {albedo.shape}, grid is {grid.shape}")
    s = _unit(_vec3(sun_direction, "sun_direction"))
    cam = _vec3(camera_centre_km, "camera_centre_km")
    pos = surface_positions(grid, height_km, dirs=dirs)
    # Normals from positions relative to the tangent point, in float32 (cm precision over a
    # 1000 km grid; half the memory traffic of float64).
    normals = surface_normals((pos - R_MOON_KM * grid.centre).astype(np.float32))
    cos_i, cos_e, phase = photometry.photometric_angles(normals, s, cam - pos)
    refl = photometry.reflectance(model, cos_i, cos_e, phase, hapke_params=hapke_params)
    lit = cast_shadows(grid, pos, s) if shadows else np.ones(grid.shape)
    radiance = (albedo * refl * lit).astype(np.float32)
    return radiance, {"cos_i": cos_i, "cos_e": cos_e, "phase_deg": phase, "lit": lit}


def _sphere_t(origins, dirs, radius):
    b = np.einsum("ij,ij->i", origins, dirs)
    c = np.einsum("ij,ij->i", origins, origins) - radius**2
    disc = b * b - c
    root = np.sqrt(np.where(disc >= 0, disc, np.nan))
    return -b - root, -b + root


def cast_rays(grid: LocalGrid, height_km: np.ndarray, origins, dirs, *,
              step_cells: float = 1.0, refine: int = 3, tile: int = 8):
    """First intersection of rays with the heightfield.

    Parameters
    ----------
    grid : LocalGrid
    height_km : ndarray, shape (rows, cols)
    origins : array_like, shape (N, 3)
        Ray origins (ME km), outside the surface.
    dirs : array_like, shape (N, 3)
        Ray directions (normalised here).
    step_cells : float, optional
        March step as a horizontal distance in grid cells.
    refine : int, optional
        Regula-falsi steps refining each crossing inside its bracket.
    tile : int, optional
        Cells per side of the coarse tiles whose (dilated) maximum heights let the march skip
        ``tile`` cells at a time where the ray is certainly above the surface.

    Returns
    -------
    col, row : ndarray, shape (N,)
        Fractional grid indices of the hit (NaN where the ray misses the surface or leaves
        the grid).
    t_km : ndarray, shape (N,)
        Distance along the ray to the hit, km (NaN on a miss).
    """
    o = np.asarray(origins, dtype=float)
    d = _unit(np.asarray(dirs, dtype=float))
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise ValueError(f"origins and dirs must both be (N, 3), got {o.shape}, {d.shape}")
    if height_km.shape != grid.shape:
        raise ValueError(f"height_km has shape {height_km.shape}, grid is {grid.shape}")
    n = o.shape[0]
    h = np.asarray(height_km, dtype=float)
    h_lo, h_hi = float(np.nanmin(h)) - 1e-3, float(np.nanmax(h)) + 1e-3
    t_in, t_far = _sphere_t(o, d, R_MOON_KM + h_hi)
    t_inner, _ = _sphere_t(o, d, R_MOON_KM + h_lo)
    t_out = np.where(np.isfinite(t_inner), t_inner, t_far)
    t_in = np.maximum(t_in, 0.0)
    valid = np.isfinite(t_in) & np.isfinite(t_out) & (t_out > t_in)

    # Per-ray scalars: along the ray the gnomonic coordinates are ratios of linear functions
    # of t and |p|^2 is a quadratic, so a height test costs a few flops and one look-up.
    a0, b0 = o @ grid.centre, d @ grid.centre
    a1, b1 = o @ grid.e1, d @ grid.e1
    a2, b2 = o @ grid.e2, d @ grid.e2
    oo = np.einsum("ij,ij->i", o, o)
    od2 = 2.0 * np.einsum("ij,ij->i", o, d)
    x0, y0, inv_step = grid.x0, grid.y0, 1.0 / grid.step
    uniform = grid.uniform

    def index(k, t):
        w = a0[k] + t * b0[k]
        if uniform:
            return ((a1[k] + t * b1[k]) / w - x0) * inv_step, \
                ((a2[k] + t * b2[k]) / w - y0) * inv_step
        return grid.to_index((a1[k] + t * b1[k]) / w, (a2[k] + t * b2[k]) / w)

    def above(k, t):
        col, row = index(k, t)
        rho = np.sqrt(oo[k] + t * (od2[k] + t))
        surf = ndimage.map_coordinates(h, [row, col], order=1, mode="constant", cval=np.nan,
                                       prefilter=False)
        return rho - R_MOON_KM - surf, col, row

    # Horizontal distance per unit t: sine of the angle between the ray and the local vertical.
    p_in = o + np.where(valid, t_in, 0.0)[:, None] * d
    cos_v = np.abs(np.einsum("ij,ij->i", _unit(p_in), d))
    sin_v = np.sqrt(np.clip(1.0 - cos_v**2, 1e-8, 1.0))
    dt_all = step_cells * grid.step_km / sin_v
    t_star = -0.5 * od2                       # closest approach to the Moon's centre

    # Coarse level: the maximum height over each tile and the two rings of tiles around it
    # bounds the surface under any ray segment that starts in the tile and spans at most
    # `tile` cells (the segments are 0.8 tile long; the second ring absorbs the growth of
    # the horizontal speed along grazing rays and the gnomonic scale).
    ny, nx = h.shape
    tile = max(int(tile), 1)
    ty, tx = -(-ny // tile), -(-nx // tile)
    hp = np.full((ty * tile, tx * tile), -np.inf)
    hp[:ny, :nx] = np.nan_to_num(h, nan=-np.inf)
    ceiling = ndimage.maximum_filter(hp.reshape(ty, tile, tx, tile).max(axis=(1, 3)), size=5,
                                     mode="nearest")
    dt_coarse = 0.8 * tile * dt_all if tile > 1 else np.full(n, np.inf)

    def z_of(k, t):
        return np.sqrt(oo[k] + t * (od2[k] + t)) - R_MOON_KM

    def tile_ceiling(k, t):
        col, row = index(k, t)
        ti = np.clip(np.nan_to_num(row, nan=-1.0) // tile, 0, ty - 1).astype(np.intp)
        tj = np.clip(np.nan_to_num(col, nan=-1.0) // tile, 0, tx - 1).astype(np.intp)
        return ceiling[ti, tj]

    lo = np.full(n, np.nan)
    hi = np.full(n, np.nan)
    f_lo = np.full(n, np.nan)
    f_hi = np.full(n, np.nan)
    idx = np.nonzero(valid)[0]
    t_cur = t_in[idx]
    while idx.size:
        t_nxt = np.minimum(t_cur + dt_coarse[idx], t_out[idx])
        z_min = np.minimum(z_of(idx, t_cur), z_of(idx, t_nxt))
        ts = t_star[idx]
        inner = (ts > t_cur) & (ts < t_nxt)
        if inner.any():
            z_min[inner] = np.minimum(z_min[inner], z_of(idx[inner], ts[inner]))
        cand = z_min <= tile_ceiling(idx, t_cur)
        found = np.zeros(idx.size, dtype=bool)
        if cand.any():
            # Fine march inside the candidate segments.
            ci = np.nonzero(cand)[0]
            k = idx[ci]
            tp = t_cur[ci]
            tend = t_nxt[ci]
            fp, _, _ = above(k, tp)
            fp = np.where(np.isnan(fp), 1.0, fp)
            live = np.arange(ci.size)
            while live.size:
                kk = k[live]
                tn = np.minimum(tp[live] + dt_all[kk], tend[live])
                f, _, _ = above(kk, tn)
                hit = f <= 0
                hk = kk[hit]
                lo[hk], hi[hk], f_lo[hk], f_hi[hk] = tp[live][hit], tn[hit], fp[live][hit], f[hit]
                found[ci[live[hit]]] = True
                go = ~hit & (tn < tend[live])
                tp[live[go]] = tn[go]
                fp[live[go]] = np.where(np.isnan(f[go]), 1.0, f[go])
                live = live[go]
        keep = ~found & (t_nxt < t_out[idx])
        idx, t_cur = idx[keep], t_nxt[keep]

    # Refine each bracket by regula-falsi steps, then a final interpolation.
    idx = np.nonzero(np.isfinite(hi))[0]
    a, b = lo[idx], hi[idx]
    fa, fb = np.nan_to_num(f_lo[idx], nan=1.0), f_hi[idx]
    for _ in range(refine):
        denom = np.where(fa - fb != 0, fa - fb, 1.0)
        tm = np.clip(a + (b - a) * fa / denom, a, b)
        fm, _, _ = above(idx, tm)
        fm = np.nan_to_num(fm, nan=1.0)
        below = fm <= 0
        b, fb = np.where(below, tm, b), np.where(below, fm, fb)
        a, fa = np.where(below, a, tm), np.where(below, fa, fm)
    t_hit = np.full(n, np.nan)
    col = np.full(n, np.nan)
    row = np.full(n, np.nan)
    if idx.size:
        denom = np.where(fa - fb != 0, fa - fb, 1.0)
        tm = np.clip(a + (b - a) * fa / denom, a, b)
        _, c_i, r_i = above(idx, tm)
        t_hit[idx], col[idx], row[idx] = tm, c_i, r_i
    return col, row, t_hit


def apply_sensor(radiance_image: np.ndarray, *, rng: np.random.Generator, bits: int = 8,
                 psf_sigma_px: float = 0.7, full_well_e: float = 20000.0,
                 read_noise_e: float = 20.0, exposure_percentile: float = 99.5,
                 exposure_level: float = 0.85, bias_dn: float = 0.0):
    """Turn a radiance image into digital numbers: PSF, photon and read noise, quantisation.

    The exposure is automatic: the ``exposure_percentile`` of the (blurred) radiance maps to
    ``exposure_level`` of the full well.

    Parameters
    ----------
    radiance_image : ndarray, shape (H, W)
        I/F; NaN (space) is treated as 0.
    rng : numpy.random.Generator
        Source of the noise.
    bits : int, optional
        ADC depth (8 or 12, or up to 16).
    psf_sigma_px : float, optional
        Gaussian PSF standard deviation, pixels (0 for none).
    full_well_e, read_noise_e : float, optional
        Full well and read noise, electrons.
    exposure_percentile, exposure_level : float, optional
        Auto-exposure setting.
    bias_dn : float, optional
        Offset added before quantisation, DN.

    Returns
    -------
    dn : ndarray, shape (H, W), uint8 (bits <= 8) or uint16
    exposure : dict
        ``e_per_unit_radiance``, ``gain_e_per_dn``, ``bits``.
    """
    if radiance_image.ndim != 2:
        raise ValueError(f"radiance_image must be 2-D, got {radiance_image.shape}")
    if not 1 <= bits <= 16:
        raise ValueError(f"bits must be 1..16, got {bits}")
    img = np.nan_to_num(radiance_image.astype(np.float64), nan=0.0)
    if psf_sigma_px > 0:
        img = ndimage.gaussian_filter(img, psf_sigma_px, mode="nearest")
    ref = float(np.percentile(img, exposure_percentile))
    scale = exposure_level * full_well_e / ref if ref > 0 else 0.0
    electrons = rng.poisson(np.clip(img * scale, 0.0, None)).astype(np.float64)
    electrons += rng.normal(0.0, read_noise_e, size=img.shape)
    max_dn = 2**bits - 1
    gain = full_well_e / max_dn
    dn = np.clip(np.rint(electrons / gain + bias_dn), 0, max_dn)
    dtype = np.uint8 if bits <= 8 else np.uint16
    return dn.astype(dtype), {"e_per_unit_radiance": scale, "gain_e_per_dn": gain, "bits": bits}


def draw_fiducials(image: np.ndarray, uv_px, *, size_px: int = 9, value=None) -> np.ndarray:
    """Draw cross-shaped fiducial marks (bright, 1 px wide) into a copy of an image.

    Parameters
    ----------
    image : ndarray, shape (H, W)
    uv_px : array_like, shape (M, 2)
        Mark centres in pixel coordinates (centre of pixel [0, 0] at (0.5, 0.5)).
    size_px : int, optional
        Arm length, pixels.
    value : number, optional
        Pixel value of the marks (default the dtype's maximum).

    Returns
    -------
    ndarray
        Same shape and dtype.
    """
    out = image.copy()
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    if value is None:
        value = np.iinfo(out.dtype).max if np.issubdtype(out.dtype, np.integer) else 1.0
    h, w = out.shape
    for u, v in uv:
        c, r = int(np.floor(u)), int(np.floor(v))
        r0, r1 = max(r - size_px, 0), min(r + size_px + 1, h)
        c0, c1 = max(c - size_px, 0), min(c + size_px + 1, w)
        if 0 <= r < h:
            out[r, c0:c1] = value
        if 0 <= c < w:
            out[r0:r1, c] = value
    return out
