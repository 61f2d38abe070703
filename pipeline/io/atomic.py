"""Atomic file writing: the one way the project writes a file that others may read.

The data go to a temporary file in the destination's folder, which replaces the destination
only when complete (``os.replace``); on any error the temporary file is removed and the
destination is untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from pipeline.core.errors import InputError


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """Open a temporary file that atomically becomes ``path`` when the block ends.

    Parameters
    ----------
    path : str or Path
        Destination; its folder is created when missing. An existing folder there, or a
        file where a folder of its path should be, raises
        :class:`~pipeline.core.errors.InputError` before anything is written.
    mode : {"w", "wb"}
        Text or binary.
    **open_kwargs
        Passed to :func:`open` (e.g. ``newline=""`` for CSV, ``encoding``).

    Examples
    --------
    >>> with atomic_write("/tmp/x.txt") as fh:  # doctest: +SKIP
    ...     fh.write("done\\n")
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder; expected a file to write")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise InputError(path, "a part of its folder is a file, not a folder") from None
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    if mode == "w":
        open_kwargs.setdefault("encoding", "utf-8")
    try:
        with os.fdopen(fd, mode, **open_kwargs) as fh:
            yield fh
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
