"""The reference crater catalogue: loading and spatial selection.

The unified catalogue (``data/catalogue/unified.parquet``, built by
:mod:`pipeline.catalogue.build`) holds one row per crater with its centre in MOON_ME
(``x_km, y_km, z_km`` at the LOLA height of the centre). :class:`Catalogue` keeps a
:class:`scipy.spatial.cKDTree` on those points and answers

* :meth:`Catalogue.select`: craters inside a sphere or an ME-axis-aligned cube of a given
  radius (half-side) around a latitude/longitude/height; the radius is in units of
  R = ``R_MOON_KM`` by default, as in the seed's HeightsComparison. The sphere is the tree's
  Euclidean ball, the cube its Chebyshev (``p = inf``) ball: both exact, no post-filter.
* :meth:`Catalogue.within_footprint`: craters whose centre lies inside an image footprint
  (a lat/lon polygon with great-circle edges, any longitude range, dateline and poles
  included), above a minimum diameter.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from matplotlib.path import Path as MplPath
from scipy.spatial import cKDTree

from pipeline.core.config import DEFAULT_CATALOGUE
from pipeline.core.errors import InputError
from pipeline.geometry.selenography import (
    R_MOON_KM,
    SEED_UNIT_RADIUS_KM,
    latlon_to_xyz,
    octant,
    wrap_lon_deg,
    xyz_to_seed,
)

__all__ = [
    "SCHEMA",
    "METADATA_KEY",
    "REQUIRED_COLUMNS",
    "DEFAULT_CATALOGUE",
    "Catalogue",
    "load_catalogue",
]

SCHEMA = "selenofix.catalogue/1"
METADATA_KEY = "selenofix.catalogue"

#: Columns every catalogue has, with their kind: "f" float, "i" integer, "s" string.
REQUIRED_COLUMNS: dict[str, str] = {
    "id": "s", "source": "s", "source_id": "s", "lat_deg": "f", "lon_deg": "f",
    "diameter_km": "f", "h_km": "f", "radius_km": "f", "x_km": "f", "y_km": "f", "z_km": "f",
    "xi": "f", "eta": "f", "zeta": "f", "octant": "i", "n_sources": "i", "name": "s",
}

_KIND_CHECK = {"f": pa.types.is_floating, "i": pa.types.is_integer,
               "s": lambda t: pa.types.is_string(t) or pa.types.is_large_string(t)}

#: Largest angular radius (deg) of a footprint polygon around its centre (gnomonic test).
_MAX_FOOTPRINT_RADIUS_DEG = 80.0


def _check_table(table: pa.Table) -> str | None:
    """Return what is wrong with a catalogue table, or None."""
    missing = [c for c in REQUIRED_COLUMNS if c not in table.column_names]
    if missing:
        return f"missing catalogue columns {missing}"
    for c, kind in REQUIRED_COLUMNS.items():
        if not _KIND_CHECK[kind](table.schema.field(c).type):
            return f"column {c!r} has type {table.schema.field(c).type}, expected kind {kind!r}"
    return None


class Catalogue:
    """A crater catalogue with a spatial index on its ME centres.

    Parameters
    ----------
    table : pyarrow.Table
        At least the columns of :data:`REQUIRED_COLUMNS` (``docs/catalogue.md``); finite
        ``x_km, y_km, z_km`` and unique ``id``.
    path : Path, optional
        Where it was read from (for messages).

    Raises
    ------
    ValueError
        If the table lacks a column, has non-finite centres or repeated ids.

    Examples
    --------
    >>> cat = Catalogue.from_arrays([0.0, 10.0], [0.0, 20.0], [5.0, 30.0])
    >>> cat.select(0.0, 0.0, 0.01).tolist()      # a sphere of radius 0.01 R = 17.4 km
    [0]
    """

    def __init__(self, table: pa.Table, *, path: Path | None = None):
        problem = _check_table(table)
        if problem:
            raise ValueError(problem)
        self.table = table
        self.path = None if path is None else Path(path)
        self._columns: dict[str, np.ndarray] = {}
        self.xyz_km = np.ascontiguousarray(
            np.column_stack([self.column("x_km"), self.column("y_km"), self.column("z_km")]),
            dtype=np.float64)
        self.xyz_km.flags.writeable = False  # shared by every user of a loaded catalogue
        if not np.all(np.isfinite(self.xyz_km)):
            raise ValueError("x_km, y_km, z_km must be finite")
        ids = table.column("id")
        if pc.count_distinct(ids).as_py() != len(ids):
            raise ValueError("catalogue ids are not unique")
        self._tree: cKDTree | None = None
        self._dr: float | None = None

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return self.table.num_rows

    def __repr__(self) -> str:
        return f"Catalogue({len(self)} craters, path={str(self.path)!r})"

    def column(self, name: str) -> np.ndarray:
        """A column as a numpy array (cached; strings as an object array).

        Parameters
        ----------
        name : str
            Column name.

        Returns
        -------
        ndarray, shape (N,)
        """
        if name not in self._columns:
            col = self.table.column(name)
            if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
                arr = np.array(col.to_pylist(), dtype=object)
            else:
                arr = col.to_numpy()
            if arr.flags.writeable:  # (Arrow's zero-copy views are read-only already)
                arr.flags.writeable = False
            self._columns[name] = arr
        return self._columns[name]

    __getitem__ = column

    @property
    def metadata(self) -> dict:
        """The provenance record of the file (build command, sources, thresholds), or {}."""
        raw = (self.table.schema.metadata or {}).get(METADATA_KEY.encode())
        return json.loads(raw) if raw else {}

    @property
    def tree(self) -> cKDTree:
        """The cKDTree on ``xyz_km`` (built on first use)."""
        if self._tree is None:
            self._tree = cKDTree(self.xyz_km)
        return self._tree

    def _max_height_km(self) -> float:
        """Largest ``| |xyz| - R |`` of the catalogue, km (cached)."""
        if self._dr is None:
            r = np.linalg.norm(self.xyz_km, axis=1)
            self._dr = float(np.max(np.abs(r - R_MOON_KM))) if r.size else 0.0
        return self._dr

    def members_table(self) -> pa.Table:
        """Every source entry of every crater, one row each (empty if no ``members`` column).

        Returns
        -------
        pyarrow.Table
            ``row`` (index of the crater in this catalogue), ``id`` (its id), then the member
            fields ``source, source_id, lat_deg, lon_deg, diameter_km, offset_km`` (offset
            from the crater's kept position, km). The representative member comes first.
        """
        if "members" not in self.table.column_names:
            return pa.table({"row": pa.array([], pa.int64()), "id": pa.array([], pa.string())})
        m = self.table.column("members").combine_chunks()
        flat = pc.list_flatten(m)
        row = pc.list_parent_indices(m)
        cols = {"row": row, "id": self.table.column("id").take(row)}
        for f in flat.type:
            cols[f.name] = flat.field(f.name)
        return pa.table(cols)

    def rows_of_ids(self, ids) -> np.ndarray:
        """The row of each crater id, -1 for an id not in this catalogue.

        Parameters
        ----------
        ids : array_like of str, shape (M,)

        Returns
        -------
        ndarray of int64, shape (M,)
        """
        found = pc.index_in(pa.array(np.asarray(ids, dtype=object).reshape(-1), pa.string()),
                            value_set=self.table.column("id"))
        return found.fill_null(-1).to_numpy(zero_copy_only=False).astype(np.int64)

    def rows(self, index) -> pa.Table:
        """The rows at ``index`` (an index array from a query), as a pyarrow Table."""
        return self.table.take(pa.array(np.asarray(index, dtype=np.int64)))

    # ------------------------------------------------------------------ queries
    def select_xyz(self, center_km, radius_km: float, *, shape: str = "sphere") -> np.ndarray:
        """Craters whose ME centre lies in a sphere or axis-aligned cube around a point.

        Parameters
        ----------
        center_km : array_like, shape (3,)
            Centre of the region, MOON_ME km.
        radius_km : float
            Sphere radius, or cube half-side, km (>= 0). The boundary is included.
        shape : {"sphere", "cube"}
            Euclidean ball, or the cube ``max(|dx|, |dy|, |dz|) <= radius_km``.

        Returns
        -------
        ndarray of int64, shape (K,)
            Sorted row indices.
        """
        c = np.asarray(center_km, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"center_km must be 3 finite numbers, got shape {c.shape}")
        if shape not in ("sphere", "cube"):
            raise ValueError(f"shape must be 'sphere' or 'cube', got {shape!r}")
        r = float(radius_km)
        if not r >= 0:
            raise ValueError(f"radius must be >= 0, got {radius_km}")
        p = 2.0 if shape == "sphere" else np.inf
        idx = self.tree.query_ball_point(c, r, p=p, return_sorted=True)
        return np.asarray(idx, dtype=np.int64)

    def select(self, lat_deg: float, lon_deg: float, radius: float, *, shape: str = "sphere",
               unit: str = "R", h_km: float = 0.0) -> np.ndarray:
        """Craters inside a sphere or ME-axis-aligned cube around a selenographic point.

        Parameters
        ----------
        lat_deg, lon_deg : float
            Planetocentric latitude and east longitude of the centre, degrees (any range).
        radius : float
            Sphere radius or cube half-side, in ``unit``.
        shape : {"sphere", "cube"}
            See :meth:`select_xyz`.
        unit : {"R", "km", "seed"}
            ``"R"``: units of R = ``R_MOON_KM`` (the project's default); ``"km"``; ``"seed"``:
            units of the seed's mean radius 1738.1 km, as HeightsComparison states its
            selection radius ("in fractions of the mean lunar radius"; 0.04 % larger).
        h_km : float, optional
            Height of the centre above the reference sphere, km (default 0: on the sphere).

        Returns
        -------
        ndarray of int64, shape (K,)
            Sorted row indices (use :meth:`rows` or :meth:`column`).
        """
        scale = {"R": R_MOON_KM, "km": 1.0, "seed": SEED_UNIT_RADIUS_KM}.get(unit)
        if scale is None:
            raise ValueError(f"unit must be 'R', 'km' or 'seed', got {unit!r}")
        try:
            lat_deg, lon_deg, h_km = float(lat_deg), float(lon_deg), float(h_km)
        except (TypeError, ValueError):
            raise ValueError("lat_deg, lon_deg, h_km must be scalars (one centre)") from None
        if not np.isfinite(lat_deg) or abs(lat_deg) > 90 or not np.isfinite(lon_deg):
            raise ValueError(f"bad centre lat={lat_deg} lon={lon_deg}")
        radius_km = float(radius) * scale
        # scalar trigonometry: much faster than the array path for one point
        phi, lam = np.radians(lat_deg), np.radians(lon_deg)
        r = R_MOON_KM + float(h_km)
        c = np.array([r * np.cos(phi) * np.cos(lam), r * np.cos(phi) * np.sin(lam),
                      r * np.sin(phi)])
        return self.select_xyz(c, radius_km, shape=shape)

    def within_footprint(self, polygon_latlon=None, *, camera=None, pose=None,
                         min_diameter_km: float = 0.0) -> np.ndarray:
        """Craters whose centre lies inside an image footprint.

        The polygon's vertices are joined by great-circle arcs. The test is exact on the
        sphere: vertices and centres are projected gnomonically about the polygon's mean
        direction (where great circles are straight lines) and tested with
        :meth:`matplotlib.path.Path.contains_points`; longitudes need no unwrapping, so a
        footprint across the dateline or around a pole works as any other. Candidates come
        from the tree (a ball around the polygon's cap).

        Parameters
        ----------
        polygon_latlon : array_like, shape (M, 2), optional
            Vertices ``(lat_deg, lon_deg)`` in order (either orientation), M >= 3, all within
            80 deg of their mean direction. Not needed when ``camera`` and ``pose`` are given.
        camera, pose : optional
            A camera and :class:`pipeline.geometry.camera.Pose`: the polygon is
            :func:`pipeline.geometry.camera.footprint` of the image on the sphere.
        min_diameter_km : float, optional
            Keep craters with ``diameter_km >= min_diameter_km``.

        Returns
        -------
        ndarray of int64, shape (K,)
            Sorted row indices.
        """
        if polygon_latlon is None:
            if camera is None or pose is None:
                raise ValueError("give polygon_latlon, or camera and pose")
            from pipeline.geometry.camera import footprint

            polygon_latlon, _ = footprint(camera, pose)
        poly = np.asarray(polygon_latlon, dtype=float)
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
            raise ValueError(f"polygon_latlon must have shape (M>=3, 2), got {poly.shape}")
        if not np.all(np.isfinite(poly)) or np.any(np.abs(poly[:, 0]) > 90):
            raise ValueError("polygon_latlon must be finite with latitudes in [-90, 90]")
        v = latlon_to_xyz(poly[:, 0], poly[:, 1], radius_km=1.0)
        c = v.sum(axis=0)
        if np.linalg.norm(c) < 1e-9:
            raise ValueError("polygon has no mean direction (spans the sphere)")
        c /= np.linalg.norm(c)
        cos_rho = float(np.min(v @ c))
        if cos_rho < np.cos(np.radians(_MAX_FOOTPRINT_RADIUS_DEG)):
            raise ValueError(f"polygon reaches more than {_MAX_FOOTPRINT_RADIUS_DEG} deg from "
                             "its centre: too large for a footprint")
        # candidates: |p - R c| <= 2 r_max sin(rho/2) + max|r - R| for any p within rho of c
        dr = self._max_height_km()
        sin_half = np.sqrt(max(0.0, (1.0 - cos_rho) / 2.0))
        ball = 2.0 * (R_MOON_KM + dr) * sin_half + dr + 1e-6
        cand = np.asarray(self.tree.query_ball_point(R_MOON_KM * c, ball), dtype=np.int64)
        if min_diameter_km > 0 and cand.size:
            cand = cand[self.column("diameter_km")[cand] >= min_diameter_km]
        if cand.size == 0:
            return cand
        # tangent-plane basis at c
        e1 = np.cross([0.0, 0.0, 1.0], c)
        if np.linalg.norm(e1) < 1e-9:
            e1 = np.array([1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(c, e1)

        def gnomonic(u):
            w = u / (u @ c)[:, None]
            return np.column_stack([w @ e1, w @ e2])

        p = self.xyz_km[cand]
        front = p @ c > 0
        cand, p = cand[front], p[front]
        inside = MplPath(gnomonic(v)).contains_points(gnomonic(p))
        return np.sort(cand[inside])

    # ------------------------------------------------------------------ building
    @classmethod
    def from_arrays(cls, lat_deg, lon_deg, diameter_km, *, h_km=0.0, ids=None, names=None,
                    source: str = "synthetic",
                    seed_unit_radius_km: float = SEED_UNIT_RADIUS_KM) -> Catalogue:
        """A catalogue from centres and diameters (synthetic catalogues, tests, benchmarks).

        Parameters
        ----------
        lat_deg, lon_deg, diameter_km : array_like, shape (N,)
            Centres (planetocentric, deg) and diameters (km).
        h_km : float or array_like, shape (N,), optional
            Heights of the centres above the reference sphere, km.
        ids, names : sequence of str, optional
            Unique ids (default ``"<source>:<row>"``) and names (default "").
        source : str, optional
            The ``source`` value of every row.
        seed_unit_radius_km : float, optional
            Unit of xi, eta, zeta.

        Returns
        -------
        Catalogue
        """
        lat = np.asarray(lat_deg, dtype=float)
        n = lat.size
        lon = wrap_lon_deg(np.asarray(lon_deg, dtype=float))
        dia = np.asarray(diameter_km, dtype=float)
        if lat.shape != (n,) or lon.shape != (n,) or dia.shape != (n,):
            raise ValueError("lat_deg, lon_deg, diameter_km must be 1-D of one length")
        h = np.broadcast_to(np.asarray(h_km, dtype=float), (n,))
        xyz = latlon_to_xyz(lat, lon, h)
        seed = xyz_to_seed(xyz, unit_radius_km=seed_unit_radius_km)
        source_id = np.arange(n).astype(str)
        if ids is None:
            ids = np.char.add(f"{source}:", source_id)
        table = pa.table({
            "id": pa.array(np.asarray(ids, dtype=str)), "source": pa.array([source] * n,
                                                                        pa.string()),
            "source_id": pa.array(source_id), "lat_deg": lat, "lon_deg": lon,
            "diameter_km": dia, "h_km": h, "radius_km": R_MOON_KM + h,
            "x_km": xyz[:, 0], "y_km": xyz[:, 1], "z_km": xyz[:, 2],
            "xi": seed[:, 0], "eta": seed[:, 1], "zeta": seed[:, 2],
            "octant": octant(xyz).astype(np.int8), "n_sources": np.ones(n, np.int8),
            "name": pa.array([""] * n if names is None else list(names), pa.string()),
        })
        return cls(table)


def load_catalogue(path: str | Path | None = None) -> Catalogue:
    """Read a catalogue Parquet file.

    Parameters
    ----------
    path : str or Path, optional
        The file; default :data:`DEFAULT_CATALOGUE` (``data/catalogue/unified.parquet``).

    Returns
    -------
    Catalogue
        Shared within the process: a second call for the same file, unchanged (same size
        and modification time), returns the same object, whose arrays are read-only (the
        stages identify, resect and heights each load it: 0.05 s each for the shipped
        51,012 rows).

    Raises
    ------
    InputError
        The file is missing, not Parquet, of another schema, lacks a column, has non-finite
        centres or repeated ids.
    """
    path = DEFAULT_CATALOGUE if path is None else Path(path)
    if not path.is_file():
        raise InputError(path, "catalogue file not found")
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    cat = _LOADED.get(key)
    if cat is None:
        cat = _read_catalogue(path)
        if len(_LOADED) >= 4:
            _LOADED.pop(next(iter(_LOADED)))
        _LOADED[key] = cat
    return cat


_LOADED: dict[tuple, Catalogue] = {}  # load_catalogue's catalogues, oldest first


def _read_catalogue(path: Path) -> Catalogue:
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise InputError(path, f"not a readable Parquet catalogue ({exc})") from None
    raw = (table.schema.metadata or {}).get(METADATA_KEY.encode())
    if raw is not None:
        try:
            schema = json.loads(raw).get("schema")
        except (ValueError, AttributeError):
            raise InputError(path, "catalogue metadata is not a JSON object") from None
        if schema != SCHEMA:
            raise InputError(path, f"catalogue schema is {schema!r}, expected {SCHEMA!r}")
    try:
        return Catalogue(table, path=path)
    except ValueError as exc:
        raise InputError(path, str(exc)) from None


def catalogue_near(cat, center_km: np.ndarray, *, reach_km: float,
                   min_diameter_km: float = 0.0, radius_km: float = R_MOON_KM) -> np.ndarray:
    """Rows of the catalogue within ``reach_km`` (great circle) of the sub-camera point."""
    up = np.asarray(center_km, float) / np.linalg.norm(center_km)
    xyz = cat.xyz_km
    cosang = xyz @ up / np.linalg.norm(xyz, axis=1)
    ok = cosang >= np.cos(min(reach_km / radius_km, np.pi))
    ok &= np.asarray(cat.column("diameter_km"), float) >= min_diameter_km
    return np.flatnonzero(ok)
