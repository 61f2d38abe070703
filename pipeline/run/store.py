"""The store of intermediates: keyed, versioned, complete-or-absent stage directories.

Layout (CONVENTIONS)::

    OUT/<image_id>/<NN>_<stage>/v<version>-<key>/   the stage's files + manifest.json
    OUT/<image_id>/<NN>_<stage>/latest -> v<version>-<key>
    OUT/<image_id>/<NN>_<stage>/.lock               flock held while computing
    OUT/<image_id>/<NN>_<stage>/.tmp-*              a computation in progress (or killed)

A version directory exists only when complete: the stage writes into a temporary directory,
``manifest.json`` is written last, and the directory is renamed into place. The key is
``sha256(canonical JSON of stage, version, config section, upstream keys, input digests)``,
first 12 hex digits.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import secrets
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"
MANIFEST_SCHEMA = "selenofix.manifest/1"
KEY_LENGTH = 12
_digest_cache: dict[tuple[str, int, int], str] = {}


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: the same data always gives the same text."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha256_file(path: str | Path) -> str:
    """The SHA-256 of a file's bytes (cached per path, size and modification time)."""
    path = Path(path)
    st = path.stat()
    cache_key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if cache_key not in _digest_cache:
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        _digest_cache[cache_key] = h.hexdigest()
    return _digest_cache[cache_key]


def resource_files(path: str | Path) -> list[Path]:
    """The files that make up a resource: a PDS3 label brings its detached ``.IMG``."""
    path = Path(path)
    files = [path]
    if path.suffix.lower() == ".lbl":
        for sibling in path.parent.glob(path.stem + ".*"):
            if sibling.suffix.lower() == ".img":
                files.append(sibling)
    return files


def resource_digest(path: str | Path) -> str:
    """One digest over all the files of a resource."""
    files = resource_files(path)
    if len(files) == 1:
        return sha256_file(files[0])
    return hashlib.sha256("".join(sha256_file(f) for f in files).encode()).hexdigest()


def stage_key(name: str, version: int, config: Mapping[str, Any],
              upstream: Mapping[str, str], digests: Mapping[str, str]) -> str:
    """The key of a stage computation (12 hex digits)."""
    doc = {"stage": name, "version": version, "config": config, "upstream": upstream,
           "inputs": digests}
    return hashlib.sha256(canonical_json(doc).encode()).hexdigest()[:KEY_LENGTH]


class StageStore:
    """The directory of one stage of one image.

    Parameters
    ----------
    image_dir : Path
        ``OUT/<image_id>``.
    index : int
        1-based position of the stage in the pipeline (the ``NN`` of the directory name).
    name : str
        Stage name.
    """

    def __init__(self, image_dir: Path, index: int, name: str):
        self.image_dir = Path(image_dir)
        self.name = name
        self.root = self.image_dir / f"{index:02d}_{name}"

    def version_dir(self, version: int, key: str) -> Path:
        """Where the result of (version, key) lives."""
        return self.root / f"v{version}-{key}"

    def find_complete(self, version: int, key: str) -> Path | None:
        """The complete directory for (version, key), or None."""
        d = self.version_dir(version, key)
        return d if manifest_ok(d) else None

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the stage's lock (blocks while another process computes this stage)."""
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".lock", "a+") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    def clean_stale(self) -> None:
        """Remove temporary directories left by killed runs (call with the lock held)."""
        for d in self.root.glob(".tmp-*"):
            shutil.rmtree(d, ignore_errors=True)
        for d in self.root.glob(".old-*"):
            shutil.rmtree(d, ignore_errors=True)

    def new_tmp(self) -> Path:
        """A fresh temporary directory to compute into."""
        d = self.root / f".tmp-{os.getpid()}-{secrets.token_hex(4)}"
        d.mkdir(parents=True)
        return d

    def commit(self, tmp: Path, version: int, key: str, manifest: Mapping[str, Any]) -> Path:
        """Write the manifest last, then move the temporary directory into place.

        An existing directory of the same key (``--force``) is replaced.
        """
        write_manifest(tmp / MANIFEST, manifest)
        final = self.version_dir(version, key)
        if final.exists():
            old = self.root / f".old-{secrets.token_hex(4)}"
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
        self.set_latest(final)
        return final

    def set_latest(self, final: Path) -> None:
        """Point ``latest`` at a version directory (atomic symlink replacement)."""
        link = self.root / "latest"
        tmp = self.root / f".latest-{secrets.token_hex(4)}"
        os.symlink(final.name, tmp)
        os.replace(tmp, link)

    def latest(self) -> Path | None:
        """The version directory ``latest`` points at, if complete."""
        link = self.root / "latest"
        if not link.is_symlink() and not link.exists():
            return None
        target = link.resolve()
        return target if manifest_ok(target) else None


def output_digests(stage_dir: str | Path) -> dict[str, str]:
    """The SHA-256 of every file of a stage directory but its manifest, by relative path."""
    stage_dir = Path(stage_dir)
    return {str(p.relative_to(stage_dir)): sha256_file(p)
            for p in sorted(stage_dir.rglob("*")) if p.is_file() and p.name != MANIFEST}


def changed_outputs(stage_dir: str | Path, manifest: Mapping[str, Any]) -> list[str]:
    """The files of a complete stage directory that differ from what its manifest recorded.

    Parameters
    ----------
    stage_dir : path
        A ``v<version>-<key>`` directory.
    manifest : mapping
        Its manifest; one without ``file_sha256`` (no digests to check against) is taken
        as it is.

    Returns
    -------
    list of str
        Relative paths that are missing or whose SHA-256 changed (empty: intact).
    """
    recorded = manifest.get("file_sha256")
    if not recorded:
        return []
    stage_dir = Path(stage_dir)
    changed = []
    for name, digest in sorted(recorded.items()):
        f = stage_dir / name
        if not f.is_file() or sha256_file(f) != digest:
            changed.append(name)
    return changed


def write_manifest(path: Path, manifest: Mapping[str, Any]) -> None:
    """Write a manifest (flushed to disk before the directory is renamed)."""
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(manifest, fh, indent=2, allow_nan=False)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())


def manifest_ok(stage_dir: Path) -> bool:
    """Whether ``stage_dir`` holds a manifest that reads as a JSON object: one cut short or
    damaged (a full disk, an edit) leaves the stage not computed, to be computed again."""
    try:
        return isinstance(read_manifest(stage_dir), dict)
    except (OSError, ValueError, RecursionError):
        return False


def read_manifest(stage_dir: Path) -> dict[str, Any]:
    """Read the manifest of a complete stage directory."""
    with open(Path(stage_dir) / MANIFEST, encoding="utf-8") as fh:
        return json.load(fh)
