"""The image sidecar, schema ``selenofix.image/1`` (see docs/conventions.md).

A JSON file beside the image that says which camera took it, where the navigation prior puts
the camera and where the Sun is. :func:`load_sidecar` validates it and refuses a missing key,
a wrong type or a non-finite number with an :class:`~pipeline.core.errors.InputError` that names the
file and the key.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.errors import InputError
from pipeline.geometry.selenography import R_MOON_KM
from pipeline.io.atomic import atomic_write

#: The smallest distance from the Moon's centre of a camera, km: the lowest lunar ground
#: (about 9.1 km below the reference sphere, in the South Pole-Aitken basin) less 1 km.
MIN_CAMERA_RADIUS_KM = R_MOON_KM - 10.0
#: The largest, km: 2.6 times the Earth's distance (a position in metres is 1000 times too far).
MAX_CAMERA_RADIUS_KM = 1.0e6

SCHEMA = "selenofix.image/1"
FRAME = "MOON_ME"
_REQUIRED_CAMERA = ("model", "width", "height", "fx", "fy", "cx", "cy")


@dataclass(frozen=True)
class Prior:
    """The navigation estimate that the fix improves on (ME frame, km)."""

    position_km: np.ndarray
    position_sigma_km: float
    cam_from_world_rotation: np.ndarray
    attitude_sigma_deg: float
    frame: str = FRAME


@dataclass(frozen=True)
class Sidecar:
    """A validated ``selenofix.image/1`` sidecar.

    Attributes
    ----------
    path : Path
        The JSON file it was read from.
    image_id : str
    time_utc : str
    camera : dict
        The camera block as written (validated for the required keys only; the camera model
        itself is built by :func:`pipeline.geometry.camera.camera_from_sidecar`).
    prior : Prior
    sun_direction : ndarray, shape (3,)
        Unit vector from the Moon's centre towards the Sun, ME frame.
    extra : dict
        Unknown top-level keys, kept as they are.
    raw : dict
        The whole JSON document.
    """

    path: Path
    image_id: str
    time_utc: str
    camera: dict
    prior: Prior
    sun_direction: np.ndarray
    extra: dict = field(default_factory=dict)
    raw: dict = field(default_factory=dict)


def sidecar_path_for(image_path: str | Path) -> Path:
    """Return the sidecar path beside an image.

    ``IMAGE.json`` with the image's extension replaced (``AS15-M-0297.png`` ->
    ``AS15-M-0297.json``); when that does not exist but ``AS15-M-0297.png.json`` does, that.
    """
    image_path = Path(image_path)
    stem_json = image_path.with_suffix(".json")
    full_json = image_path.with_name(image_path.name + ".json")
    if not stem_json.exists() and full_json.exists():
        return full_json
    return stem_json


def _number(doc: dict, key: str, where: str, path: Path, *, positive: bool = False) -> float:
    if key not in doc:
        raise InputError(path, f"missing key '{where}{key}'")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(path, f"key '{where}{key}' must be a number, got {type(value).__name__}")
    try:
        value = float(value)
    except OverflowError:  # an integer of hundreds of digits
        raise InputError(path, f"key '{where}{key}' is too large a number") from None
    if not math.isfinite(value):
        raise InputError(path, f"key '{where}{key}' is not a finite number ({value})")
    if positive and value <= 0:
        raise InputError(path, f"key '{where}{key}' must be positive, got {value}")
    return value


def _string(doc: dict, key: str, where: str, path: Path) -> str:
    if key not in doc:
        raise InputError(path, f"missing key '{where}{key}'")
    if not isinstance(doc[key], str) or not doc[key]:
        raise InputError(path, f"key '{where}{key}' must be a non-empty string")
    return doc[key]


def _block(doc: dict, key: str, path: Path) -> dict:
    if key not in doc:
        raise InputError(path, f"missing key '{key}'")
    if not isinstance(doc[key], dict):
        raise InputError(path, f"key '{key}' must be an object, got {type(doc[key]).__name__}")
    return doc[key]


def _array(doc: dict, key: str, where: str, path: Path, shape: tuple[int, ...]) -> np.ndarray:
    if key not in doc:
        raise InputError(path, f"missing key '{where}{key}'")
    try:
        arr = np.array(doc[key], dtype=float)
    except (TypeError, ValueError, OverflowError, RecursionError):
        raise InputError(path, f"key '{where}{key}' must be numbers of shape {shape}") from None
    if arr.shape != shape:
        raise InputError(path, f"key '{where}{key}' must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(path, f"key '{where}{key}' holds a non-finite number")
    return arr


def _frame(doc: dict, where: str, path: Path) -> str:
    frame = doc.get("frame", FRAME)
    if frame != FRAME:
        raise InputError(path, f"key '{where}frame' must be '{FRAME}', got {frame!r}")
    return frame


def validate_sidecar(doc: Any, path: str | Path) -> Sidecar:
    """Validate a parsed sidecar document.

    Parameters
    ----------
    doc : object
        The parsed JSON.
    path : str or Path
        The file it came from (for messages).

    Returns
    -------
    Sidecar

    Raises
    ------
    InputError
        Naming the file and the first key at fault.
    """
    with np.errstate(all="ignore"):  # numbers near 1e308 overflow to inf: refused below
        return _validate(doc, Path(path))


def _validate(doc: Any, path: Path) -> Sidecar:
    if not isinstance(doc, dict):
        raise InputError(path, "sidecar must be a JSON object")
    schema = _string(doc, "schema", "", path)
    if schema != SCHEMA:
        raise InputError(path, f"key 'schema' must be '{SCHEMA}', got {schema!r}")
    image_id = _string(doc, "image_id", "", path)
    problem = image_id_problem(image_id)
    if problem:
        raise InputError(path, f"key 'image_id' {problem}")
    time_utc = _string(doc, "time_utc", "", path)
    try:  # ISO 8601 (a trailing Z or an offset accepted), as SPICE-like tools read it
        datetime.fromisoformat(time_utc.strip().rstrip("Z").replace(" ", "T"))
    except ValueError:
        raise InputError(path, f"key 'time_utc' must be an ISO 8601 time, got {time_utc!r}"
                         ) from None

    camera = _block(doc, "camera", path)
    _string(camera, "model", "camera.", path)
    for key in ("width", "height"):
        value = _number(camera, key, "camera.", path, positive=True)
        if value != int(value):
            raise InputError(path, f"key 'camera.{key}' must be an integer, got {value}")
    for key in ("fx", "fy"):
        _number(camera, key, "camera.", path, positive=True)
    for key in ("cx", "cy"):
        _number(camera, key, "camera.", path)

    prior_doc = _block(doc, "prior", path)
    frame = _frame(prior_doc, "prior.", path)
    rotation = _array(prior_doc, "cam_from_world_rotation", "prior.", path, (3, 3))
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0:
        raise InputError(path, "key 'prior.cam_from_world_rotation' is not a rotation matrix")
    prior = Prior(
        position_km=_array(prior_doc, "position_km", "prior.", path, (3,)),
        position_sigma_km=_number(prior_doc, "position_sigma_km", "prior.", path, positive=True),
        cam_from_world_rotation=rotation,
        attitude_sigma_deg=_number(prior_doc, "attitude_sigma_deg", "prior.", path, positive=True),
        frame=frame,
    )
    r_km = float(np.linalg.norm(prior.position_km))
    if r_km < MIN_CAMERA_RADIUS_KM:
        raise InputError(path, f"key 'prior.position_km' is {r_km:.6g} km from the Moon's "
                               f"centre, under its lowest ground ({MIN_CAMERA_RADIUS_KM:g} "
                               "km): is it in km, in MOON_ME?")
    if r_km > MAX_CAMERA_RADIUS_KM:
        raise InputError(path, f"key 'prior.position_km' is {r_km:.6g} km from the Moon's "
                               f"centre, beyond {MAX_CAMERA_RADIUS_KM:.0e} km: is it in km "
                               "(not m)?")
    sun_doc = _block(doc, "sun", path)
    _frame(sun_doc, "sun.", path)
    sun = _array(sun_doc, "direction", "sun.", path, (3,))
    norm = float(np.linalg.norm(sun))
    if abs(norm - 1.0) > 1e-3:
        raise InputError(path, f"key 'sun.direction' must be a unit vector, its norm is {norm:.6g}")
    known = {"schema", "image_id", "time_utc", "camera", "prior", "sun"}
    extra = {k: v for k, v in doc.items() if k not in known}
    return Sidecar(path=path, image_id=image_id, time_utc=time_utc, camera=camera, prior=prior,
                   sun_direction=sun / norm, extra=extra, raw=doc)


#: Most bytes (UTF-8) of an ``image_id``: it names a folder, and file systems take 255.
MAX_IMAGE_ID_BYTES = 128
#: Names an ``image_id`` cannot take: the files and folders a batch keeps beside the images'
#: folders in ``OUT`` (the batch index, its report, unpacked archives, shared caches).
RESERVED_IMAGE_IDS = ("index.html", "index.sqlite", "index.sqlite-wal", "index.sqlite-shm",
                      "index.sqlite-journal", "_cache")


def image_id_problem(image_id: str) -> str:
    """What makes ``image_id`` unfit to name a result folder, or ``""``.

    A plain name (no ``/`` or ``\\``, not ``.`` or ``..``, not starting with ``.``: hidden
    and kept for the batch's ``.inputs``), of printable characters (no control character:
    NUL, newline, tab...; no lone surrogate), at most :data:`MAX_IMAGE_ID_BYTES` bytes in
    UTF-8, and none of :data:`RESERVED_IMAGE_IDS` (compared without case).
    """
    try:
        size = len(image_id.encode("utf-8"))
    except UnicodeEncodeError:
        return "holds a lone surrogate (not valid Unicode text)"
    if "/" in image_id or "\\" in image_id or image_id in (".", ".."):
        return f"must be a plain name (no / or \\), got {image_id!r}"
    bad = next((c for c in image_id if not c.isprintable()), None)
    if bad is not None:
        return f"holds the control character {bad!r}, got {image_id!r}"
    if size > MAX_IMAGE_ID_BYTES:
        return f"is {size} bytes long, over the {MAX_IMAGE_ID_BYTES} taken (it names a folder)"
    if image_id.startswith("."):
        return f"must not start with '.' (hidden; '.inputs' is the batch's), got {image_id!r}"
    if image_id.lower() in RESERVED_IMAGE_IDS:
        return f"{image_id!r} is reserved for the batch's own files in OUT"
    return ""


def _reject_constant(name: str):
    raise ValueError(f"{name} is not valid JSON")


def load_sidecar(path: str | Path) -> Sidecar:
    """Read and validate a sidecar file.

    Parameters
    ----------
    path : str or Path
        The JSON file.

    Returns
    -------
    Sidecar

    Raises
    ------
    InputError
        When the file is missing, is not JSON, or fails validation.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "sidecar not found (give --meta FILE or put IMAGE.json beside it)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(path, f"not a valid JSON sidecar ({exc})") from None
    except RecursionError:
        raise InputError(path, "not a valid JSON sidecar (nested too deeply)") from None
    return validate_sidecar(doc, path)


def write_json_atomic(path: str | Path, doc: Any) -> None:
    """Write a JSON document atomically (temporary file in the same folder, then rename)."""
    with atomic_write(path) as fh:
        json.dump(doc, fh, indent=2, allow_nan=False, default=_to_jsonable)
        fh.write("\n")


def _to_jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def write_sidecar(path: str | Path, doc: dict) -> Sidecar:
    """Validate a sidecar document and write it atomically.

    Parameters
    ----------
    path : str or Path
        Where to write it.
    doc : dict
        The document (numpy arrays are converted to lists).

    Returns
    -------
    Sidecar
        The validated sidecar.
    """
    plain, sidecar = check_sidecar(doc, path)
    write_json_atomic(path, plain)
    return sidecar


def check_sidecar(doc: dict, path: str | Path) -> tuple[dict, Sidecar]:
    """A sidecar document as plain JSON values, validated, without writing it.

    Parameters
    ----------
    doc : dict
        The document (numpy arrays are converted to lists).
    path : str or Path
        The file it is for (named in errors).

    Returns
    -------
    plain : dict
    sidecar : Sidecar

    Raises
    ------
    InputError
        When a value is NaN or infinite, or the document is not a valid sidecar.
    """
    try:
        plain = json.loads(json.dumps(doc, default=_to_jsonable, allow_nan=False))
    except ValueError:
        raise InputError(path, "a value of the sidecar is NaN or infinite") from None
    return plain, validate_sidecar(plain, path)
