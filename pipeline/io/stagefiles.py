"""The stage files that later stages, reports and commands read: schema, writer and reader.

One owner per file (docs/outputs.md describes each):

* ``craters.csv`` (detect): the CONVENTIONS columns, then the evidence behind the confidence;
* ``matches.csv`` (identify): ``detection, catalogue_id, inlier`` and extra numeric columns;
* ``residuals.csv`` (resect): each inlier, detected minus reprojected, and its noise;
* ``fix.json`` (resect, and the runner's copy): the ``selenofix.fix/1`` record;
* ``heights.csv`` and ``octants.csv`` (heights): each point's height comparison, and the
  seed's Table 2 columns per octant.

Numbers are written with four decimals (``nan`` for a missing value), those of heights.csv and
octants.csv with six (km, to the millimetre).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.errors import StageError
from pipeline.io.atomic import atomic_write
from pipeline.io.sidecar import write_json_atomic

#: ``craters.csv``: the CONVENTIONS columns (centre, ellipse, diameter, confidence) ...
CRATER_COLUMNS = ("u_px", "v_px", "a_px", "b_px", "angle_deg", "diameter_px", "diameter_km",
                  "confidence")
#: ... then the centre in the corrected image and the evidence behind the confidence
#: (:func:`pipeline.detect.crater_detection.rim_confidence`).
CRATER_EXTRA_COLUMNS = ("u_corr_px", "v_corr_px", "ncc", "rim_agreement", "amplitude", "vote",
                        "from_votes", "rim_balance", "rim_contrast")
#: the columns every reader of ``craters.csv`` needs
CRATER_REQUIRED = ("u_px", "v_px", "diameter_px")

MATCH_COLUMNS = ("detection", "catalogue_id", "inlier")

RESIDUAL_COLUMNS = ("detection", "catalogue_id", "u_px", "v_px", "du_px", "dv_px",
                    "u_proj_px", "v_proj_px", "sigma_px", "normalised", "u_centre_px",
                    "v_centre_px", "sigma_det_px")

HEIGHT_COLUMNS = ("detection", "catalogue_id", "kind", "lat_deg", "lon_deg", "h_idw_km",
                  "h_dem_km", "delta_km", "sigma_km", "octant", "p", "rms_km", "n_ref")
OCTANT_COLUMNS = ("octant", "n_points", "P", "RMS_km", "H_N_km", "H_km", "delta_km",
                  "sigma_km")

FIX_SCHEMA = "selenofix.fix/1"
#: the keys a ``fix.json`` lists first, in this order; the others follow as they were given
FIX_FIRST_KEYS = ("schema", "image_id", "status", "reason", "frame", "position_km",
                  "position_cov_km2", "cam_from_world_rotation", "latitude_deg",
                  "longitude_deg", "altitude_km", "seed_xi_eta_zeta", "n_detected",
                  "n_candidates", "n_inliers", "reprojection_rms_px")


def format_number(x: Any) -> str:
    """A stage file's number: four decimals, ``nan`` for a non-finite value."""
    x = float(x)
    return "nan" if not math.isfinite(x) else f"{x:.4f}"


def parse_flag(text: str | None) -> bool:
    """A CSV boolean as the stages write it (``1``/``0``; ``true``/``True`` also read)."""
    return text in ("1", "true", "True")


def read_rows(path: str | Path) -> list[dict[str, str]]:
    """Every row of a stage CSV as a dict of its text; ``[]`` when the file does not exist."""
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _read_table(path: Path) -> tuple[list[str], list[list[str]]]:
    try:
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None) or []
            return header, list(reader)
    except OSError as exc:
        raise StageError(f"{path}: cannot read ({exc.strerror})") from None


# --- craters.csv ---------------------------------------------------------------------------

def write_craters(path: str | Path, columns: Mapping[str, Sequence[float]]) -> None:
    """Write ``craters.csv``: one row per detection, :data:`CRATER_COLUMNS` then
    :data:`CRATER_EXTRA_COLUMNS`, each column given as a sequence of N numbers."""
    cols = (*CRATER_COLUMNS, *CRATER_EXTRA_COLUMNS)
    n = len(columns["u_px"])
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(cols)
        for i in range(n):
            w.writerow([format_number(columns[c][i]) for c in cols])


def read_craters(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``craters.csv`` -> centres (N, 2) in raw pixels and diameters (N,) in pixels.

    Raises
    ------
    StageError
        The file cannot be read, lacks :data:`CRATER_REQUIRED` or has a row without numbers.
    """
    path = Path(path)
    header, rows = _read_table(path)
    if rows and not all(c in header for c in CRATER_REQUIRED):
        raise StageError(f"{path}: needs the columns {', '.join(CRATER_REQUIRED)}")
    if not rows:
        return np.zeros((0, 2)), np.zeros(0)
    iu, iv, idia = (header.index(c) for c in CRATER_REQUIRED)
    try:
        uv = np.array([[float(r[iu]), float(r[iv])] for r in rows]).reshape(-1, 2)
        d = np.array([float(r[idia]) for r in rows]).reshape(-1)
    except (ValueError, IndexError):
        raise StageError(f"{path}: a row without numbers in u_px, v_px, diameter_px") from None
    return uv, d


# --- matches.csv ---------------------------------------------------------------------------

def write_matches(path: str | Path, det: np.ndarray, ids: np.ndarray, inlier: np.ndarray,
                  extra: Mapping[str, np.ndarray] | None = None) -> None:
    """Write ``matches.csv``: detection row (M,), catalogue id (M,), inlier flag (M,), then
    each ``extra`` column (M,) with four decimals."""
    extra = extra or {}
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*MATCH_COLUMNS, *extra])
        for k in range(len(det)):
            w.writerow([int(det[k]), ids[k], int(bool(inlier[k])),
                        *(f"{float(v[k]):.4f}" for v in extra.values())])


def read_matches(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``matches.csv`` -> detection rows (M,) int, catalogue ids (M,) object, inliers (M,)."""
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise StageError(f"{path}: cannot read ({exc.strerror})") from None
    det = np.array([int(r["detection"]) for r in rows], dtype=int)
    ids = np.array([r["catalogue_id"] for r in rows], dtype=object)
    inl = np.array([parse_flag(r["inlier"]) for r in rows], dtype=bool)
    return det, ids, inl


def inlier_matches(path: str | Path) -> dict[int, str]:
    """``matches.csv``'s inliers: detection row -> catalogue id."""
    det, ids, inl = read_matches(path)
    return {int(d): str(i) for d, i, ok in zip(det, ids, inl, strict=True) if ok}


# --- residuals.csv -------------------------------------------------------------------------

def write_residuals(path: str | Path, det_rows: np.ndarray, cat_ids: np.ndarray,
                    values: Mapping[str, np.ndarray]) -> None:
    """Write ``residuals.csv``: detection row (K,), catalogue id (K,), then each of
    :data:`RESIDUAL_COLUMNS`' numeric columns from ``values`` (K,) with four decimals."""
    numeric = RESIDUAL_COLUMNS[2:]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(RESIDUAL_COLUMNS)
        for k in range(len(det_rows)):
            w.writerow([int(det_rows[k]), cat_ids[k],
                        *(f"{float(values[c][k]):.4f}" for c in numeric)])


def read_residuals(path: str | Path, *, need: Sequence[str] = ()) -> list[dict[str, str]]:
    """``residuals.csv`` as rows of text; ``need`` names columns that must be present.

    Raises
    ------
    StageError
        The file cannot be read or lacks a column of ``need``.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise StageError(f"{path}: cannot read ({exc.strerror})") from None
    if rows and not all(k in rows[0] for k in need):
        raise StageError(f"{path}: needs the columns {', '.join(need)}")
    return rows


# --- fix.json ------------------------------------------------------------------------------

def ordered_fix(fix: Mapping[str, Any]) -> dict[str, Any]:
    """The fix record with :data:`FIX_FIRST_KEYS` first, as plain JSON values."""
    out = {k: fix[k] for k in FIX_FIRST_KEYS if k in fix}
    out.update({k: v for k, v in fix.items() if k not in out})
    return json.loads(json.dumps(out, default=float))


def write_fix(path: str | Path, fix: Mapping[str, Any]) -> None:
    """Write a ``fix.json`` atomically, its keys in the order of :func:`ordered_fix`."""
    write_json_atomic(path, ordered_fix(fix))


def read_fix(path: str | Path) -> dict[str, Any]:
    """A ``fix.json`` as a dict.

    Raises
    ------
    StageError
        The file cannot be read, is not JSON, or is not a ``selenofix.fix/1`` object.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise StageError(f"{path}: cannot read ({exc.strerror})") from None
    except (ValueError, RecursionError):
        raise StageError(f"{path}: not JSON") from None
    if not isinstance(doc, dict) or doc.get("schema") != FIX_SCHEMA:
        raise StageError(f"{path}: not a {FIX_SCHEMA} record")
    return doc


# --- heights.csv, octants.csv ---------------------------------------------------------------

def _write_dict_rows(path: str | Path, columns: Sequence[str],
                     rows: Sequence[Mapping[str, Any]]) -> None:
    """Rows of exactly ``columns``; a float with six decimals, anything else as ``str``."""
    with atomic_write(path, newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(columns))
        wr.writeheader()
        for r in rows:
            wr.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})


def write_heights(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write ``heights.csv`` atomically: one row per point, the keys :data:`HEIGHT_COLUMNS`."""
    _write_dict_rows(path, HEIGHT_COLUMNS, rows)


def write_octants(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write ``octants.csv`` atomically: one row per octant, the keys :data:`OCTANT_COLUMNS`
    (:func:`pipeline.science.heights_comparison.octant_table`)."""
    _write_dict_rows(path, OCTANT_COLUMNS, rows)
