"""Raster input and output through rasterio/GDAL: the one image reader of the project.

Reads PNG, TIFF/GeoTIFF, ISIS3 cubes, PDS3 (``.LBL``/``.IMG``), PDS4 and PGM; writes TIFF
(GDAL) and PNG (OpenCV's libpng, faster for debug pictures). A missing, unreadable or
truncated file raises :class:`~pipeline.core.errors.InputError`.
"""

from __future__ import annotations

import os
import struct
import tempfile
import warnings
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from rasterio.errors import NotGeoreferencedWarning, RasterioError

from pipeline.core.errors import InputError

MIN_SIZE_PX = 1


def read_image(path: str | Path, *, band: int = 1) -> tuple[np.ndarray, dict[str, Any]]:
    """Read one band of an image as float32, nodata as NaN.

    Parameters
    ----------
    path : str or Path
        The image file. For PDS3 give the ``.LBL`` (or an ``.IMG`` with an attached label).
    band : int, optional
        1-based band number.

    Returns
    -------
    image : ndarray, shape (H, W), float32
        Pixel values (DN, or calibrated values for float cubes); NaN where the file says
        nodata (including ISIS special pixels).
    profile : dict
        rasterio's profile of the source (driver, dtype, width, height, crs, transform,
        nodata), plus ``path`` and ``bits`` (bit depth of the stored samples).

    Raises
    ------
    InputError
        When the file is missing, not a raster GDAL can read, truncated, or has no such band.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "image not found")
    if not path.is_file():
        raise InputError(path, "not a file")
    _check_png(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path) as src:
                if band < 1 or band > src.count:
                    raise InputError(path, f"has {src.count} band(s), band {band} asked for")
                masked = src.read(band, masked=True)
                profile = dict(src.profile)
                profile["path"] = str(path)
                profile["bits"] = np.dtype(src.dtypes[band - 1]).itemsize * 8
    except InputError:
        raise
    except (RasterioError, OSError, ValueError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(path, f"unreadable image ({message})") from None
    image = np.ma.filled(masked.astype(np.float32), np.nan)
    if image.ndim != 2 or min(image.shape) < MIN_SIZE_PX:
        raise InputError(path, f"image has an unusable shape {image.shape}")
    return image, profile


_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _check_png(path: Path) -> None:
    """Refuse a truncated or corrupted PNG (GDAL's PNG driver fills the missing rows with 0).

    Walks the chunk list and checks each chunk's CRC and that the file ends with IEND.
    """
    with open(path, "rb") as fh:
        if fh.read(8) != _PNG_MAGIC:
            return
        while True:
            head = fh.read(8)
            if len(head) < 8:
                raise InputError(path, "truncated PNG (no IEND chunk)")
            length, kind = struct.unpack(">I4s", head)
            data = fh.read(length)
            crc = fh.read(4)
            if len(data) < length or len(crc) < 4:
                raise InputError(path, f"truncated PNG (chunk {kind.decode('latin-1')} cut short)")
            if zlib.crc32(kind + data) != struct.unpack(">I", crc)[0]:
                raise InputError(path, f"corrupted PNG (bad CRC in chunk {kind.decode('latin-1')})")
            if kind == b"IEND":
                return


def write_tiff(path: str | Path, image: np.ndarray, *, profile: dict | None = None,
               nodata: float | None = None, tags: dict[str, str] | None = None) -> None:
    """Write a single- or multi-band TIFF atomically (LZW-compressed).

    Parameters
    ----------
    path : str or Path
        Destination.
    image : ndarray, shape (H, W) or (B, H, W)
        Samples; the dtype is kept.
    profile : dict, optional
        A source profile to copy (e.g. its CRS and transform), updated for this array.
    nodata : float, optional
        Nodata value to record.
    tags : dict of str, optional
        Dataset metadata (GDAL tags) to record.
    """
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3:
        raise ValueError(f"image must have shape (H, W) or (B, H, W), got {np.shape(image)}")
    out = {k: v for k, v in (profile or {}).items() if k in ("crs", "transform")}
    out.update(driver="GTiff", dtype=arr.dtype.name, count=arr.shape[0], height=arr.shape[1],
               width=arr.shape[2], compress="lzw")
    if nodata is not None:
        out["nodata"] = nodata
    _write_atomic(path, arr, out, tags=tags)


def stretch_u8(image: np.ndarray, valid: np.ndarray | None = None, *,
               percentiles: tuple[float, float] = (1.0, 99.0)) -> np.ndarray:
    """8-bit display of an image, linear between two percentiles of its valid pixels.

    Parameters
    ----------
    image : (H, W) float
        Any units; NaN allowed.
    valid : (H, W) bool, optional
        Pixels the percentiles are taken over (default: the finite ones; NaNs are excluded
        either way).
    percentiles : (2,) float
        Values (percent) mapped to 0 and 255.

    Returns
    -------
    (H, W) uint8
        NaN shown as the low value; all zeros when no pixel is valid.
    """
    a = np.asarray(image, dtype=float)
    if a.ndim != 2:
        raise ValueError(f"image must be (H, W), got {a.shape}")
    m = np.isfinite(a) if valid is None else (np.asarray(valid, bool) & np.isfinite(a))
    vals = a[m]
    if vals.size == 0:
        return np.zeros(a.shape, np.uint8)
    lo, hi = np.percentile(vals, percentiles)
    return np.clip((np.nan_to_num(a, nan=lo) - lo) / max(hi - lo, 1e-6) * 255, 0,
                   255).astype(np.uint8)


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write an 8-bit grey (H, W) or RGB(A) (H, W, 3|4) PNG atomically.

    Encoded by OpenCV (libpng) at zlib level 1 with the "up" row filter: a 1 Mpx RGB debug
    picture in 47 ms, against 77 ms with libpng's adaptive filters and 84 ms through GDAL at
    the same level (0.30 s at GDAL's default level 6), at the same size to 1 % (measured on
    a ``trn_dense`` identify picture). Lossless: the pixels read back are the ones given.
    """
    import cv2

    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"write_png wants uint8, got {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)  # OpenCV's channel order
    elif arr.ndim == 3 and arr.shape[2] == 4:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGBA2BGRA)
    elif arr.ndim != 2:
        raise ValueError(f"image must be (H, W) or (H, W, 3|4), got {np.shape(image)}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(arr),
                           [cv2.IMWRITE_PNG_COMPRESSION, 1,
                            cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP])
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode the PNG")
    from pipeline.io.atomic import atomic_write

    with atomic_write(path, "wb") as fh:
        fh.write(buf.tobytes())


def _write_atomic(path: str | Path, arr: np.ndarray, profile: dict, *,
                  tags: dict[str, str] | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(tmp, "w", **profile) as dst:
                dst.write(arr)
                if tags:
                    dst.update_tags(**tags)
        Path(tmp + ".aux.xml").unlink(missing_ok=True)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
