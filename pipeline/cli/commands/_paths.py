"""Argument types for the paths a sub-command writes: checked before any work is done.

A file to write that is an existing folder, or a folder to write into that is an existing
file (or lies under one), is a user's mistake; argparse reports it as one line, exit status 2,
before the command computes anything. Not a sub-command (no ``register``).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _file_above(path: Path) -> Path | None:
    """The first existing ancestor of ``path`` that is not a folder, or None."""
    for parent in path.parents:
        if parent.exists():
            return None if parent.is_dir() else parent
    return None


def output_file(text: str) -> Path:
    """An argparse ``type``: a file the command writes (created with its folders)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: is a folder; give the file to write")
    blocker = _file_above(path)
    if blocker is not None:
        raise argparse.ArgumentTypeError(f"{path}: {blocker} is a file, not a folder")
    return path


def output_folder(text: str) -> Path:
    """An argparse ``type``: a folder the command writes into (created when missing)."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: is a file; give a folder to write into")
    blocker = _file_above(path)
    if blocker is not None:
        raise argparse.ArgumentTypeError(f"{path}: {blocker} is a file, not a folder")
    return path
