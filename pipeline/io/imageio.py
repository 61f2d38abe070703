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


#: Weights of R, G and B in the luminance of a colour image (ITU-R BT.601 luma, the grey a
#: viewer's greyscale and PIL's mode "L" show).
LUMA_WEIGHTS = (0.299, 0.587, 0.114)


def image_size(path: str | Path) -> tuple[int, int, int]:
    """The (height, width, bands) of an image from its header, no pixel decoded.

    Raises
    ------
    InputError
        When the file is missing or not a raster GDAL can open.
    """
    path = _existing(path)
    with _opened(path) as src:
        return src.height, src.width, src.count


def read_image(path: str | Path, *, band: int | None = None,
               max_megapixels: float | None = None,
               limit_name: str = "the limit") -> tuple[np.ndarray, dict[str, Any]]:
    """Read an image as float32 grey values, nodata as NaN.

    Parameters
    ----------
    path : str or Path
        The image file. For PDS3 give the ``.LBL`` (or an ``.IMG`` with an attached label).
    band : int, optional
        1-based band number to read as it is stored. Without it the image is read as a viewer
        shows it: one band as it is; a palette image through its palette; grey + alpha,
        RGB and RGBA (and any 3-band raster) as the luminance of R, G, B
        (:data:`LUMA_WEIGHTS`), a pixel of alpha 0 taken as nodata. More bands, or 2 or 4
        whose last is not alpha, are refused (give ``band``).
    max_megapixels : float, optional
        Refuse, from the header and before any pixel is decoded, an image of more Mpx.
    limit_name : str, optional
        The setting ``max_megapixels`` comes from, named in the refusal.

    Returns
    -------
    image : ndarray, shape (H, W), float32
        Pixel values (DN, or calibrated values for float cubes); NaN where the file says
        nodata (including ISIS special pixels) and where a value is infinite.
    profile : dict
        rasterio's profile of the source (driver, dtype, width, height, crs, transform,
        nodata), plus ``path`` and ``bits`` (bit depth of the stored samples).

    Raises
    ------
    InputError
        When the file is missing, not a raster GDAL can read, truncated, too large, or has no
        such band.
    """
    path = _existing(path)
    _check_png(path)
    try:
        with _opened(path) as src:
            if max_megapixels is not None:
                _check_megapixels(path, src, max_megapixels, limit_name)
            if band is not None and (band < 1 or band > src.count):
                raise InputError(path, f"has {src.count} band(s), band {band} asked for")
            masked = src.read(band, masked=True) if band is not None else _as_shown(path, src)
            profile = dict(src.profile)
            profile["path"] = str(path)
            profile["bits"] = np.dtype(src.dtypes[(band or 1) - 1]).itemsize * 8
        image = np.ma.filled(masked.astype(np.float32), np.nan)
    except InputError:
        raise
    except MemoryError:
        raise InputError(path, "image too large to decode in this machine's memory") from None
    except (RasterioError, OSError, ValueError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(path, f"unreadable image ({message})") from None
    if image.ndim != 2 or min(image.shape) < MIN_SIZE_PX:
        raise InputError(path, f"image has an unusable shape {image.shape}")
    image[np.isinf(image)] = np.nan  # an infinite sample is no measurement
    return image, profile


def _existing(path: str | Path) -> Path:
    path = Path(path)
    if not path.exists():
        raise InputError(path, "image not found")
    if not path.is_file():
        raise InputError(path, "not a file")
    return path


class _opened:
    """``rasterio.open`` without the not-georeferenced warning; InputError when unreadable."""

    def __init__(self, path: Path):
        self.path, self.src, self.warnings = path, None, warnings.catch_warnings()

    def __enter__(self):
        self.warnings.__enter__()
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        try:
            self.src = rasterio.open(self.path)
        except (RasterioError, OSError, ValueError) as exc:
            self.warnings.__exit__(None, None, None)
            message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputError(self.path, f"unreadable image ({message})") from None
        return self.src

    def __exit__(self, *exc):
        self.src.close()
        self.warnings.__exit__(*exc)
        return False


def _check_megapixels(path: Path, src, max_megapixels: float, limit_name: str) -> None:
    """Refuse an image over ``max_megapixels`` with the memory decoding it would take."""
    w, h = src.width, src.height
    mpx = w * h / 1e6
    if mpx > max_megapixels:
        stored = sum(np.dtype(d).itemsize for d in src.dtypes)
        need = w * h * (stored + 4 + 1)  # the samples, the float32 image, the mask
        size = f"{need / 1024**3:.1f} GiB" if need >= 1024**3 else f"{need / 1024**2:.0f} MiB"
        raise InputError(path, f"the image is {w} x {h} px ({mpx:.0f} Mpx), over {limit_name} "
                               f"({max_megapixels:g}): decoding it alone would take {size} of "
                               "memory")


def _as_shown(path: Path, src) -> np.ma.MaskedArray:
    """The grey image a viewer shows (see :func:`read_image`), masked where nodata."""
    from rasterio.enums import ColorInterp

    interp = list(src.colorinterp)
    if src.count == 1 and interp[0] == ColorInterp.palette:
        index = src.read(1, masked=True)
        table = src.colormap(1)
        data = index.filled(0)
        size = max(max(table) + 1, int(data.max()) + 1)  # past the table: alpha 0, nodata
        rgba = np.zeros((size, 4), float)
        for k, colour in table.items():
            rgba[k] = colour
        grey = rgba[:, :3] @ np.array(LUMA_WEIGHTS)
        return np.ma.masked_array(grey[data], mask=np.ma.getmaskarray(index)
                                  | (rgba[data, 3] == 0))
    if src.count == 1:
        return src.read(1, masked=True)
    alpha = interp[-1] == ColorInterp.alpha
    if src.count == 2 and alpha:
        grey = src.read(1, masked=True)
        return np.ma.masked_array(grey, mask=np.ma.getmaskarray(grey) | (src.read(2) == 0))
    if src.count == 3 or (src.count == 4 and alpha):
        rgb = src.read((1, 2, 3), masked=True)
        w = np.array(LUMA_WEIGHTS, dtype=np.float32)
        grey = np.tensordot(w, rgb.filled(0).astype(np.float32), axes=1)
        mask = np.ma.getmaskarray(rgb).any(axis=0)
        if src.count == 4:
            mask |= src.read(4) == 0
        return np.ma.masked_array(grey, mask=mask)
    names = ", ".join(c.name for c in interp)
    raise InputError(path, f"image has {src.count} bands ({names}): not grey, grey + alpha, "
                           "a palette, RGB or RGBA; give one band (e.g. gdal_translate -b 1)")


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
            crc, left = zlib.crc32(kind), length
            while left:  # in blocks: a chunk may be as large as the file
                data = fh.read(min(left, 1 << 20))
                if not data:
                    break
                crc, left = zlib.crc32(data, crc), left - len(data)
            stored = fh.read(4)
            if left or len(stored) < 4:
                raise InputError(path, f"truncated PNG (chunk {kind.decode('latin-1')} cut short)")
            if crc != struct.unpack(">I", stored)[0]:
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
