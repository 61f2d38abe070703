"""Turn command-line inputs (images, globs, directories, list files, archives) into images."""

from __future__ import annotations

import glob
import hashlib
import os
import secrets
import shutil
import stat
import tarfile
import zipfile
import zlib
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


#: Most members an archive may hold (an archive of images and sidecars has two a frame).
MAX_ARCHIVE_MEMBERS = 100_000
#: Most bytes an archive may unpack to (its members' sizes as its headers state them).
MAX_UNPACKED_BYTES = 16 * 1024**3
#: Most unpacked bytes per archive byte, for archives that unpack to more than
#: :data:`RATIO_FLOOR_BYTES` (images compress 1-10 times; a bomb thousands of times).
MAX_RATIO = 100.0
RATIO_FLOOR_BYTES = 64 * 1024**2


def _file_sha256(path: Path) -> str:
    """The SHA-256 of a file, read in blocks (an archive is never held in memory)."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def _check_members(path: Path, members: list[tuple[str, int, str]]) -> None:
    """Refuse an archive whose members (name, size in bytes, kind) are unsafe or too many or
    too large: absolute names, ``..``, links and special files, more than
    :data:`MAX_ARCHIVE_MEMBERS` members, more than :data:`MAX_UNPACKED_BYTES` in all, or a
    ratio of unpacked to packed size over :data:`MAX_RATIO`."""
    if len(members) > MAX_ARCHIVE_MEMBERS:
        raise InputError(path, f"archive holds {len(members)} members, over the "
                               f"{MAX_ARCHIVE_MEMBERS} taken")
    total = 0
    for name, size, kind in members:
        member = Path(name)
        if name.startswith(("/", "\\")) or member.is_absolute() or ".." in member.parts:
            raise InputError(path, f"archive member {name!r} is unsafe (an absolute path or "
                                   "'..')")
        if kind not in ("file", "dir"):
            raise InputError(path, f"archive member {name!r} is a {kind}; links and special "
                                   "files are not taken")
        total += size
    if total > MAX_UNPACKED_BYTES:
        raise InputError(path, f"archive unpacks to {total / 1024**3:.1f} GiB, over the "
                               f"{MAX_UNPACKED_BYTES / 1024**3:g} GiB taken")
    packed = max(path.stat().st_size, 1)
    if total > RATIO_FLOOR_BYTES and total / packed > MAX_RATIO:
        raise InputError(path, f"archive unpacks to {total / 1024**2:.0f} MiB from "
                               f"{packed / 1024**2:.1f} MiB ({total / packed:.0f} times), over "
                               f"the ratio of {MAX_RATIO:g} taken (a decompression bomb?)")


def _tar_kind(info: tarfile.TarInfo) -> str:
    if info.isfile():
        return "file"
    if info.isdir():
        return "dir"
    return "symbolic link" if info.issym() else "hard link" if info.islnk() else "special file"


def _zip_kind(info: zipfile.ZipInfo) -> str:
    mode = info.external_attr >> 16
    if stat.S_ISLNK(mode):
        return "symbolic link"
    if info.is_dir():
        return "dir"
    # a file type of 0: the writer recorded permissions only (Python's writestr, Windows)
    return "file" if stat.S_IFMT(mode) in (0, stat.S_IFREG) else "special file"


def _extract_zip(path: Path, zf: zipfile.ZipFile, into: Path) -> None:
    """Extract checked members, each cut off at the size its header states (a member whose
    data runs longer is refused: the headers are what the caps were checked against)."""
    for info in zf.infolist():
        target = into / info.filename
        if info.is_dir():
            target.mkdir(parents=True, exist_ok=True)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        left = info.file_size
        with zf.open(info) as src, open(target, "wb") as dst:
            while block := src.read(min(1 << 20, left + 1)):
                left -= len(block)
                if left < 0:
                    raise InputError(path, f"archive member {info.filename!r} holds more than "
                                           f"the {info.file_size} bytes its header states")
                dst.write(block)


def _remove_stale(into: Path, prefix: str) -> None:
    """Remove unpack folders ``<prefix>-<pid>-<random>`` whose process is gone."""
    for d in into.glob(prefix + "-*"):
        try:
            pid = int(d.name[len(prefix) + 1:].split("-", 1)[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
        except (ValueError, PermissionError):
            continue


def unpack_archive(path: Path, into: Path) -> Path:
    """Unpack an archive once into ``into/<name>-<digest>/`` and return that folder.

    The members are checked from the archive's headers before anything is written
    (:func:`_check_members`); the archive is unpacked into a folder of this process's own
    (``.<name>-<digest>.tmp-<pid>-<random>``, those of dead processes removed) and renamed
    into place, so two runs unpacking one archive at once do not mix.

    Raises
    ------
    InputError
        When the archive is unreadable, holds an unsafe member or is too large.
    """
    digest = _file_sha256(path)[:12]
    target = into / f"{path.name}-{digest}"
    if (target / ".complete").is_file():
        return target
    into.mkdir(parents=True, exist_ok=True)
    prefix = f".{path.name}-{digest}.tmp"
    _remove_stale(into, prefix)
    tmp = into / f"{prefix}-{os.getpid()}-{secrets.token_hex(4)}"
    tmp.mkdir()
    try:
        if path.name.lower().endswith(".zip"):
            with zipfile.ZipFile(path) as zf:
                _check_members(path, [(i.filename, i.file_size, _zip_kind(i))
                                      for i in zf.infolist()])
                _extract_zip(path, zf, tmp)
        else:
            with tarfile.open(path) as tf:
                members = tf.getmembers()
                _check_members(path, [(m.name, m.size, _tar_kind(m)) for m in members])
                tf.extractall(tmp, members=members, filter="data")
    except tarfile.ReadError:
        # tarfile's own message lists every compression it tried, over several lines
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(path, "unreadable archive (not a tar file, plain or gzip/bz2/xz, "
                               "or truncated)") from None
    except (tarfile.TarError, zipfile.BadZipFile, zlib.error, OSError, EOFError) as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(path, f"unreadable archive ({exc})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    (tmp / ".complete").write_text("")
    try:
        tmp.rename(target)
    except OSError:  # another run put it in place first
        shutil.rmtree(tmp, ignore_errors=True)
        if not (target / ".complete").is_file():
            raise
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
