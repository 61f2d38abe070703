"""Turn command-line inputs (images, globs, directories, list files, archives) into images."""

from __future__ import annotations

import glob
import hashlib
import shutil
import tarfile
import zipfile
from collections.abc import Iterable
from pathlib import Path

from pipeline.core.errors import InputError

#: File name endings taken as images when a directory is given.
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".cub", ".lbl", ".pgm", ".jp2", ".img")
#: A file with one of these endings is a list of images, one path a line (# comments).
LIST_SUFFIXES = (".txt", ".lst", ".list")
#: Archives are unpacked (safely: no absolute paths, no "..", no links) and their images taken.
ARCHIVE_SUFFIXES = (".tar", ".tar.gz", ".tgz", ".zip")


def _is_archive(path: Path) -> bool:
    return path.name.lower().endswith(ARCHIVE_SUFFIXES)


def unpack_archive(path: Path, into: Path) -> Path:
    """Unpack an archive once into ``into/<name>-<digest>/`` and return that folder.

    Raises
    ------
    InputError
        When the archive is unreadable or holds an unsafe member.
    """
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    target = into / f"{path.name}-{digest}"
    if (target / ".complete").is_file():
        return target
    tmp = into / f".{path.name}-{digest}.tmp"
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        if path.name.lower().endswith(".zip"):
            with zipfile.ZipFile(path) as zf:
                for name in zf.namelist():
                    member = Path(name)
                    if member.is_absolute() or ".." in member.parts:
                        raise InputError(path, f"archive member {name!r} is unsafe")
                zf.extractall(tmp)
        else:
            with tarfile.open(path) as tf:
                tf.extractall(tmp, filter="data")
    except tarfile.ReadError:
        # tarfile's own message lists every compression it tried, over several lines
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(path, "unreadable archive (not a tar file, plain or gzip/bz2/xz, "
                               "or truncated)") from None
    except (tarfile.TarError, zipfile.BadZipFile, OSError, EOFError) as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(path, f"unreadable archive ({exc})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    (tmp / ".complete").write_text("")
    if not target.exists():
        tmp.rename(target)
    return target


def expand_inputs(items: Iterable[str | Path], *, unpack_dir: Path | None = None) -> list[Path]:
    """Expand images, globs, directories, list files and archives, in order, without repeats.

    Parameters
    ----------
    items : iterable of path
        What the user named.
    unpack_dir : Path, optional
        Where archives are unpacked (required when an archive is named).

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
        if not path.exists() and any(c in str(item) for c in "*?["):
            matches = sorted(glob.glob(str(item), recursive=True))
            if not matches:
                raise InputError(str(item), "pattern matches no file")
            out.extend(expand_inputs(matches, unpack_dir=unpack_dir))
            continue
        if path.is_file() and _is_archive(path):
            if unpack_dir is None:
                raise InputError(path, "archives are taken only where an output folder is known")
            out.extend(expand_inputs([unpack_archive(path, unpack_dir)], unpack_dir=unpack_dir))
            continue
        if path.is_dir():
            found = sorted(p for p in path.rglob("*")
                           if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
                           and not _is_detached_data(p) and not p.name.startswith("."))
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
