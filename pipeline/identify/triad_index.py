"""Index of crater-triad similarity invariants for lost-in-space identification.

Each triad of catalogue craters whose three sides lie in ``[side_min_km, side_max_km]`` is
projected on the tangent plane at its centroid (gnomonic, east/south axes, the handedness of
image ``(u, v)`` for a camera looking down) and described by similarity invariants:
vertices ordered by the length of the opposite side (longest first), the two side ratios
``(b/a, c/a)``, the orientation of the ordered vertices (+1 / -1), and the diameters over
the longest side. The ratios are quantised into a hash key; lookups visit the neighbouring
bins. A nadir-looking pinhole images a locally flat surface by a similarity, so the same
invariants computed from detections match (to curvature and tilt, a few per cent).

The index is a versioned artefact (:data:`INDEX_VERSION`): an ``.npz`` file (no pickle) whose
``meta`` entry holds the build parameters and the catalogue digest; build it with
``selenofix catalogue build-index``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from pipeline.core.errors import InputError

__all__ = [
    "INDEX_VERSION",
    "IndexParams",
    "TriadIndex",
    "triad_invariants",
    "tangent_plane",
    "tangent_plane_many",
    "closed_triangles",
    "build_triad_index",
    "save_index",
    "load_index",
]

#: Bumped when the content or the meaning of the index changes.
INDEX_VERSION = 1


@dataclass(frozen=True)
class IndexParams:
    """Build parameters of a triad index (they enter its cache key)."""

    d_min_km: float = 4.0
    d_max_km: float = 80.0
    side_min_km: float = 10.0
    side_max_km: float = 70.0
    bin_width: float = 0.02
    min_ratio_gap: float = 0.03
    max_neighbours: int = 20

    def __post_init__(self):
        if not 0 <= self.d_min_km <= self.d_max_km:
            raise ValueError(f"the diameters need 0 <= d_min_km <= d_max_km, got "
                             f"{self.d_min_km:g}, {self.d_max_km:g}")
        if not 0 <= self.side_min_km <= self.side_max_km or not self.side_max_km > 0:
            raise ValueError(f"the sides need 0 <= side_min_km <= side_max_km and side_max_km "
                             f"> 0, got {self.side_min_km:g}, {self.side_max_km:g}")
        if not (self.bin_width > 0 and self.min_ratio_gap >= 0):
            raise ValueError(f"bin_width must be > 0 and min_ratio_gap >= 0, got "
                             f"{self.bin_width:g}, {self.min_ratio_gap:g}")
        if self.max_neighbours < 2:
            raise ValueError(f"max_neighbours must be >= 2 (a triad is a crater and two "
                             f"neighbours), got {self.max_neighbours}")


def triad_invariants(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Similarity invariants of 2D triangles.

    Parameters
    ----------
    p : ndarray (T, 3, 2)
        Vertices (any planar units).

    Returns
    -------
    order : ndarray (T, 3) int
        Vertex order: opposite the longest, the middle, the shortest side.
    ratios : ndarray (T, 2)
        ``(b / a, c / a)`` with ``a >= b >= c`` the sides opposite the ordered vertices.
    orient : ndarray (T,) int
        +1 when the ordered vertices turn counter-clockwise in the (x, y) axes, else -1.
    gap : ndarray (T,)
        ``min(a - b, b - c) / a``: how unambiguous the ordering is.
    """
    p = np.asarray(p, dtype=float)
    if p.ndim != 3 or p.shape[1:] != (3, 2):
        raise ValueError(f"p must be (T, 3, 2), got {p.shape}")
    opp = np.stack([np.linalg.norm(p[:, 1] - p[:, 2], axis=1),
                    np.linalg.norm(p[:, 2] - p[:, 0], axis=1),
                    np.linalg.norm(p[:, 0] - p[:, 1], axis=1)], axis=1)
    order = np.argsort(-opp, axis=1)
    s = np.take_along_axis(opp, order, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = s[:, 1:] / s[:, :1]
        gap = np.minimum(s[:, 0] - s[:, 1], s[:, 1] - s[:, 2]) / s[:, 0]
    q = np.take_along_axis(p, order[:, :, None], axis=1)
    cross = ((q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1])
             - (q[:, 1, 1] - q[:, 0, 1]) * (q[:, 2, 0] - q[:, 0, 0]))
    return order, ratios, np.where(cross > 0, 1, -1), gap


def _keys(ratios: np.ndarray, orient: np.ndarray, bin_width: float) -> np.ndarray:
    nb = int(np.ceil(1.0 / bin_width)) + 2
    i = np.floor(ratios[:, 0] / bin_width).astype(np.int64)
    j = np.floor(ratios[:, 1] / bin_width).astype(np.int64)
    return ((i * nb + j) * 2 + (orient > 0)).astype(np.int64)


def tangent_plane(xyz: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Gnomonic projection on the plane tangent at ``center`` (unit), east/south axes, km."""
    c = center / np.linalg.norm(center)
    e = np.cross([0.0, 0.0, 1.0], c)
    e = e / np.linalg.norm(e) if np.linalg.norm(e) > 1e-9 else np.array([0.0, 1.0, 0.0])
    n = np.cross(c, e)
    r = np.linalg.norm(xyz, axis=-1)
    d = xyz @ c
    scale = (r.mean() if np.ndim(r) else r) / d
    return np.stack([(xyz @ e) * scale, -(xyz @ n) * scale], axis=-1)


def tangent_plane_many(P: np.ndarray, center: np.ndarray) -> np.ndarray:
    """:func:`tangent_plane` per triad: ``P`` (T, V, 3) km on planes at ``center`` (T, 3).

    Returns (T, V, 2) km in east/south axes (the handedness of image (u, v) looking down).
    """
    cen = center / np.linalg.norm(center, axis=1, keepdims=True)
    e = np.cross(np.array([0.0, 0.0, 1.0]), cen)
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-12)
    n = np.cross(cen, e)
    sc = np.linalg.norm(P, axis=2) / np.einsum("tvk,tk->tv", P, cen)
    return np.stack([np.einsum("tvk,tk->tv", P, e) * sc, -np.einsum("tvk,tk->tv", P, n) * sc],
                    -1)


@dataclass
class TriadIndex:
    """A triad index (see module docstring).

    Attributes
    ----------
    tri : ndarray (T, 3) int32
        Catalogue rows of the ordered vertices of each triad, sorted by ``key``.
    key : ndarray (T,) int64
        Hash keys, sorted.
    ratios : ndarray (T, 2) float32
    center : ndarray (T, 3) float32
        Unit vectors of the triad centroids.
    side_km : ndarray (T,) float32
        Longest side.
    ids : ndarray (N,) str
        Catalogue ids of the rows the index refers to (a consistency check).
    params : IndexParams
    meta : dict
    """

    tri: np.ndarray
    key: np.ndarray
    ratios: np.ndarray
    center: np.ndarray
    side_km: np.ndarray
    ids: np.ndarray
    params: IndexParams
    meta: dict

    def __len__(self) -> int:
        return len(self.key)

    def lookup(self, ratios: np.ndarray, orient: np.ndarray, *, subset: np.ndarray | None = None,
               tol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Index entries whose ratios are within ``tol`` of each query (same orientation).

        Parameters
        ----------
        ratios : (Q, 2); orient : (Q,)
        subset : (T,) bool, optional
            Entries allowed (e.g. those inside the prior's region).
        tol : float
            Largest difference of each ratio (default: the bin width).

        Returns
        -------
        query : ndarray (H,) int; entry : ndarray (H,) int
            Pairs (query row, index entry).
        """
        bw = self.params.bin_width
        tol = bw if tol is None else tol
        nb = int(np.ceil(1.0 / bw)) + 2
        sel = None if subset is None else np.flatnonzero(subset)
        keys = self.key if sel is None else self.key[sel]  # still sorted
        rat = self.ratios if sel is None else self.ratios[sel]
        i0 = np.floor(ratios[:, 0] / bw).astype(np.int64)
        j0 = np.floor(ratios[:, 1] / bw).astype(np.int64)
        reach = int(np.ceil(tol / bw))
        qs, es = [], []
        for di in range(-reach, reach + 1):
            for dj in range(-reach, reach + 1):
                k = ((i0 + di) * nb + (j0 + dj)) * 2 + (orient > 0)
                lo = np.searchsorted(keys, k, "left")
                n = np.searchsorted(keys, k, "right") - lo
                tot = int(n.sum())
                if tot == 0:
                    continue
                start = np.cumsum(n) - n
                e = np.arange(tot) - np.repeat(start, n) + np.repeat(lo, n)
                q = np.repeat(np.arange(len(k)), n)
                ok = np.all(np.abs(rat[e] - ratios[q]) <= tol, axis=1)
                qs.append(q[ok])
                es.append(e[ok])
        if not qs:
            return np.zeros(0, int), np.zeros(0, int)
        q = np.concatenate(qs)
        e = np.concatenate(es)
        return q, (e if sel is None else sel[e])


def closed_triangles(pairs: np.ndarray, n: int) -> np.ndarray:
    """Every triad (i < j < k) whose three pairs are all in ``pairs``, in lexicographic order.

    Each pair (i, j) is extended by every k above j paired with j (the two-paths i-j-k), and
    kept when (i, k) is a pair too: all arrays, no Python loop over the million triads of the
    catalogue.

    Parameters
    ----------
    pairs : ndarray (P, 2) int
        Each row ``i < j``, unique, sorted (``np.unique(..., axis=0)``).
    n : int
        Nodes ``0..n-1``.

    Returns
    -------
    ndarray (T, 3) int64
    """
    i, j = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    start = np.searchsorted(i, np.arange(n + 1))  # pairs (a, .) are rows start[a]:start[a+1]
    deg = np.diff(start)[j]  # how many k above j each pair can be extended by
    rows = np.repeat(np.arange(len(pairs)), deg)
    # position of each two-path among its pair's: 0..deg-1, then the row of (j, k)
    first = np.repeat(np.cumsum(deg) - deg, deg)
    jk = start[j][rows] + (np.arange(len(rows)) - first)
    a, b, c = i[rows], j[rows], j[jk]
    code = i * n + j  # the pairs' codes, ascending as the pairs are sorted
    ok = np.isin(a * n + c, code, assume_unique=False)
    return np.stack([a[ok], b[ok], c[ok]], axis=1)


def build_triad_index(xyz_km, diameter_km, ids=None, *, params: IndexParams = IndexParams(),
                      catalogue_digest: str = "") -> TriadIndex:
    """Build the triad index of a catalogue.

    Parameters
    ----------
    xyz_km : array_like (N, 3)
        Crater centres, ME km.
    diameter_km : array_like (N,)
    ids : array_like (N,) of str, optional
        Catalogue ids (stored to check the rows on use).
    params : IndexParams
    catalogue_digest : str
        Digest of the catalogue file, stored in the metadata.

    Returns
    -------
    TriadIndex
    """
    X = np.asarray(xyz_km, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"xyz_km must be (N, 3), got {X.shape}")
    D = np.asarray(diameter_km, dtype=float)
    if D.shape != (len(X),):
        raise ValueError(f"diameter_km must be ({len(X)},), got {D.shape}")
    sel = np.flatnonzero((D >= params.d_min_km) & (D <= params.d_max_km))
    if len(sel) < 3:
        raise ValueError(f"{len(sel)} craters of {params.d_min_km:g}-{params.d_max_km:g} km: a "
                         "triad needs 3")
    tree = cKDTree(X[sel])
    # each crater pairs with at most max_neighbours nearest others within side_max_km (this
    # bounds the index where a catalogue is dense; a pair is kept if either end keeps it)
    k = min(params.max_neighbours + 1, len(sel))
    dist, nb = tree.query(X[sel], k=k, distance_upper_bound=params.side_max_km)
    a = np.repeat(np.arange(len(sel)), k - 1)
    b = nb[:, 1:].reshape(-1)
    ok = np.isfinite(dist[:, 1:].reshape(-1))
    pairs = np.unique(np.sort(np.c_[a[ok], b[ok]], axis=1), axis=0)
    if len(pairs) == 0:
        raise ValueError("no crater pairs within side_max_km: catalogue too sparse")
    tri = sel[closed_triangles(pairs, len(sel))]
    P = X[tri]  # (T, 3, 3)
    cen = P.mean(axis=1)
    cen /= np.linalg.norm(cen, axis=1, keepdims=True)
    p2 = tangent_plane_many(P, cen)
    order, ratios, orient, _ = triad_invariants(p2)
    side = np.max(np.linalg.norm(p2 - np.roll(p2, 1, axis=1), axis=2), axis=1)
    keep = side >= params.side_min_km
    shortest = np.min(np.linalg.norm(p2 - np.roll(p2, 1, axis=1), axis=2), axis=1)
    keep &= shortest >= 0.1 * params.side_min_km
    if not keep.any():
        raise ValueError(f"no triad of {len(sel)} craters has a longest side of "
                         f"{params.side_min_km:g}-{params.side_max_km:g} km")
    tri = np.take_along_axis(tri, order, axis=1)[keep]
    ratios, orient = ratios[keep], orient[keep]
    key = _keys(ratios, orient, params.bin_width)
    srt = np.argsort(key, kind="stable")
    ids_arr = np.asarray([] if ids is None else ids, dtype=str)
    meta = {"schema": "selenofix.triad_index/1", "version": INDEX_VERSION,
            "params": asdict(params), "catalogue_digest": catalogue_digest,
            "n_craters": int(len(sel)), "n_triads": int(len(srt))}
    return TriadIndex(tri=tri[srt].astype(np.int32), key=key[srt], ratios=ratios[srt]
                      .astype(np.float32), center=cen[keep][srt].astype(np.float32),
                      side_km=side[keep][srt].astype(np.float32), ids=ids_arr, params=params,
                      meta=meta)


def save_index(index: TriadIndex, path: str | Path) -> None:
    """Write an index as ``.npz`` (atomically: a temporary file of this process's own renamed
    into place, so processes building the same index at once do not write one file)."""
    import os
    import secrets

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp.npz")
    try:
        np.savez_compressed(tmp, tri=index.tri, key=index.key, ratios=index.ratios,
                            center=index.center, side_km=index.side_km, ids=index.ids,
                            meta=np.array(json.dumps(index.meta)))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_index(path: str | Path) -> TriadIndex:
    """Read an index written by :func:`save_index`; InputError when it is not one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in ("tri", "key", "ratios", "center", "side_km", "ids")}
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(path, f"not a triad index ({exc})") from None
    if meta.get("version") != INDEX_VERSION:
        raise InputError(path, f"triad index version {meta.get('version')}, "
                               f"expected {INDEX_VERSION}: rebuild it")
    try:
        params = IndexParams(**meta["params"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"triad index with bad parameters ({exc})") from None
    return TriadIndex(params=params, meta=meta, **arrays)
