"""The batch index: ``OUT/index.sqlite``, one row per input image (table ``images``).

Written by the batch driver (:mod:`pipeline.run.batch`), read by the batch report and
``status``.
"""

from __future__ import annotations

import sqlite3
import time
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


#: How long :func:`write_row` goes on retrying while another connection holds the index, s.
RETRY_S = 3600.0


def open_index(path: Path, *, timeout_s: float = 60.0) -> sqlite3.Connection:
    """Open (creating when needed) the batch index, table ``images``; a statement waits up to
    ``timeout_s`` for another connection's lock before it fails."""
    path.parent.mkdir(parents=True, exist_ok=True)
    con = sqlite3.connect(path, timeout=timeout_s)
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


def write_row(con: sqlite3.Connection, row: dict[str, Any], *,
              retry_s: float | None = None) -> None:
    """Insert or replace one image's row (the columns of :data:`COLUMNS` it has), committed.

    While another connection holds the index (``database is locked``: a reader's long
    transaction, a viewer), the write is retried, with waits growing to 5 s, for up to
    ``retry_s`` (default :data:`RETRY_S`), so what was computed is recorded, not lost.
    """
    cols = [c for c in COLUMNS if c in row]
    sql = (f"INSERT OR REPLACE INTO images ({', '.join(cols)}) VALUES "
           f"({', '.join('?' * len(cols))})")
    deadline = time.monotonic() + (RETRY_S if retry_s is None else retry_s)
    wait = 0.05
    while True:
        try:
            with con:  # one transaction: committed, or rolled back on error
                con.execute(sql, [row[c] for c in cols])
            return
        except sqlite3.OperationalError as exc:
            busy = "locked" in str(exc) or "busy" in str(exc)
            if not busy or time.monotonic() + wait > deadline:
                raise
            time.sleep(wait)
            wait = min(wait * 2, 5.0)
