"""The batch index: ``OUT/index.sqlite``, one row per input image (table ``images``).

Written by the batch driver (:mod:`pipeline.run.batch`), read by the batch report and
``status``.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

from pipeline.core.errors import InputError

INDEX_NAME = "index.sqlite"
COLUMNS = {
    "input_path": "TEXT PRIMARY KEY", "image_id": "TEXT", "status": "TEXT", "reason": "TEXT",
    "input_key": "TEXT", "stages": "TEXT", "latitude_deg": "REAL", "longitude_deg": "REAL",
    "altitude_km": "REAL", "n_detected": "INTEGER", "n_inliers": "INTEGER",
    "reprojection_rms_px": "REAL", "position_error_km": "REAL", "attitude_error_deg": "REAL",
    "elapsed_s": "REAL", "finished_utc": "TEXT", "attempts": "INTEGER",
}


def open_index(path: Path) -> sqlite3.Connection:
    """Open (creating when needed) the batch index, table ``images``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    con = sqlite3.connect(path, timeout=60)
    con.execute("PRAGMA journal_mode=WAL")
    cols = ", ".join(f"{k} {v}" for k, v in COLUMNS.items())
    con.execute(f"CREATE TABLE IF NOT EXISTS images ({cols})")
    return con


def read_index(path: str | Path) -> list[dict[str, Any]]:
    """All rows of an index, ordered by input path."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no batch index here")
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=60)
    con.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in con.execute("SELECT * FROM images ORDER BY input_path")]
    except sqlite3.OperationalError:  # created but no table yet
        return []
    finally:
        con.close()


def write_row(con: sqlite3.Connection, row: dict[str, Any]) -> None:
    """Insert or replace one image's row (the columns of :data:`COLUMNS` it has), committed."""
    cols = [c for c in COLUMNS if c in row]
    con.execute(f"INSERT OR REPLACE INTO images ({', '.join(cols)}) VALUES "
                f"({', '.join('?' * len(cols))})", [row[c] for c in cols])
    con.commit()
