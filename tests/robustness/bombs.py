"""Hostile files for the robustness tests: PNG and archive bombs, built without the memory
they would take to decode."""

from __future__ import annotations

import io
import struct
import tarfile
import zlib
from pathlib import Path


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_bomb(path: Path, width: int, height: int, *, full: bool = True) -> Path:
    """An 8-bit grey PNG of ``width`` x ``height`` zeros. With ``full`` every row is in the
    (highly compressed) IDAT stream, a valid image; without, the IDAT holds one row only (a
    file whose header alone states the size: a decoder would fail after allocating it)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    comp = zlib.compressobj(9)
    row = bytes(width + 1)
    parts = [comp.compress(row) for _ in range(height if full else 1)]
    parts.append(comp.flush())
    data = b"".join(parts)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", data)
                     + _chunk(b"IEND", b""))
    return path


class _Zeros(io.RawIOBase):
    def __init__(self, n: int):
        self.left = n

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        n = min(len(b), self.left)
        b[:n] = bytes(n)
        self.left -= n
        return n


def tar_of_zeros(path: Path, size: int, *, mode: str = "w:gz", name: str = "zeros.png") -> Path:
    """A tar (gzip'd by default) holding one member of ``size`` zero bytes, streamed."""
    with tarfile.open(path, mode, compresslevel=1) if mode.endswith("gz") else \
            tarfile.open(path, mode) as tf:
        info = tarfile.TarInfo(name)
        info.size = size
        tf.addfile(info, io.BufferedReader(_Zeros(size), 1 << 20))
    return path
