"""Turn command-line inputs (images, directories, list files) into a list of image paths."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from pipeline.errors import InputError

#: File name endings taken as images when a directory is given.
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".cub", ".lbl", ".pgm", ".jp2", ".img")
#: A file with one of these endings is a list of images, one path a line (# comments).
LIST_SUFFIXES = (".txt", ".lst", ".list")


def expand_inputs(items: Iterable[str | Path]) -> list[Path]:
    """Expand images, directories of images and list files, keeping order, without repeats.

    Parameters
    ----------
    items : iterable of path
        What the user named.

    Returns
    -------
    list of Path

    Raises
    ------
    InputError
        For a name that does not exist, or a directory or list with no images.
    """
    out: list[Path] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            found = sorted(p for p in path.iterdir()
                           if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
                           and not _is_detached_data(p))
            if not found:
                raise InputError(path, "directory holds no images")
            out.extend(found)
        elif path.is_file() and path.suffix.lower() in LIST_SUFFIXES:
            lines = [ln.split("#", 1)[0].strip() for ln in path.read_text().splitlines()]
            names = [ln for ln in lines if ln]
            if not names:
                raise InputError(path, "list file names no images")
            out.extend(p if p.is_absolute() else path.parent / p for p in map(Path, names))
        else:
            out.append(path)  # a missing file is reported when the image is read
    seen: set[Path] = set()
    unique = []
    for p in out:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def _is_detached_data(path: Path) -> bool:
    """A PDS3 ``.IMG`` whose ``.LBL`` sits beside it is read through the label."""
    return path.suffix.lower() == ".img" and any(
        s.suffix.lower() == ".lbl" for s in path.parent.glob(path.stem + ".*"))
