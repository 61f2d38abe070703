"""Reading the results of ``selenofix run`` back: the image folders of an output folder, a
fixed image's resect result, and its inputs checked against the digests its manifest
recorded (the commands that work on finished runs: ``export-isis``, ``ortho``)."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.core.errors import InputError

__all__ = ["image_dirs", "read_json", "resect_dir", "checked_input"]


def image_dirs(folders: list[Path]) -> list[Path]:
    """``OUT/<image_id>`` folders (those with a ``fix.json``) named, or held by ``OUT``
    folders named; InputError for a path that is neither."""
    dirs = []
    for f in folders:
        if (f / "fix.json").is_file():
            dirs.append(f)
        elif f.is_dir():
            found = sorted(d for d in f.iterdir() if (d / "fix.json").is_file())
            if not found:
                raise InputError(f, "no OUT/<image_id> folder with a fix.json in it")
            dirs += found
        else:
            raise InputError(f, "not a folder")
    return dirs


def read_json(path: Path) -> dict:
    """A JSON file; InputError naming it when it cannot be read or parsed."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(path, f"cannot read ({type(exc).__name__})") from None


def stage_dir(image_dir: Path, stage: str, vkey: str | None) -> Path | None:
    """The folder ``OUT/<image_id>/NN_<stage>/<vkey>`` (``vkey``: ``v<version>-<key>``, as
    ``run.json`` and ``fix.json`` name it), None when there is none."""
    found = sorted(image_dir.glob(f"[0-9][0-9]_{stage}/{vkey}")) if vkey else []
    return found[0] if found and found[0].is_dir() else None


def resect_dir(image_dir: Path, fix: dict) -> Path:
    """The resect stage folder that produced ``fix`` (its ``stages.resect`` version-key),
    refused when a file in it changed since the stage wrote it."""
    from pipeline.run.store import changed_outputs, read_manifest

    vkey = (fix.get("stages") or {}).get("resect")
    found = stage_dir(image_dir, "resect", vkey)
    if found is None:
        raise InputError(image_dir / "fix.json", f"names resect result {vkey!r}, not found")
    try:
        changed = changed_outputs(found, read_manifest(found))
    except (OSError, ValueError) as exc:
        raise InputError(found / "manifest.json", f"cannot read ({type(exc).__name__})") \
            from None
    if changed:
        raise InputError(found / changed[0], "changed since stage resect wrote it (rerun "
                                             "the image)")
    return found


def checked_input(manifest: dict, name: str, manifest_path: Path) -> Path:
    """The path of a stage's input ``name`` (``meta``, ``catalogue``, ``dem``...), refused
    when the file is gone or its SHA-256 is not the one the stage recorded."""
    from pipeline.run.store import sha256_file

    entry = (manifest.get("inputs") or {}).get(name)
    if not entry:
        raise InputError(manifest_path, f"the manifest has no input '{name}'")
    path = Path(entry["path"])
    image_id = manifest_path.parents[2].name
    if not path.is_file() or sha256_file(path) != entry["sha256"]:
        raise InputError(path, f"changed or missing since the fix of {image_id} "
                               "(rerun the image)")
    return path


def run_dem(image_dir: Path) -> Path:
    """The DEM a finished run used: ``dem.path`` of its ``config.yaml``, resolved.

    Raises
    ------
    InputError
        The config has no usable ``dem.path`` (the message says to give ``--dem``).
    """
    from pipeline.core.config import read_config_file, resolve_resource

    path = Path(image_dir) / "config.yaml"
    cfg = read_config_file(path)
    try:
        return resolve_resource(cfg["dem"]["path"])
    except (KeyError, TypeError) as exc:
        raise InputError(path, f"no usable dem.path ({type(exc).__name__}); give --dem") from None
