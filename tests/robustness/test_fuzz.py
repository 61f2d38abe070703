"""A seeded fuzz run (issue 27, 8): 1,500 generated sidecars and 1,000 damaged images.

Every one must either be taken (a sidecar then meets its invariants: a usable image_id,
finite numbers; an image is a finite-or-NaN float32 array of two dimensions) or be refused
with an InputError of one line naming the file; anything else (a traceback) fails.
"""

from __future__ import annotations

import copy
import json
import math
import struct
import time
import zlib

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.io.imageio import read_image, write_png, write_tiff
from pipeline.io.sidecar import image_id_problem, load_sidecar
from tests.pipeline.toy_data import SIDECAR

SEED = 2027
N_SIDECARS = 1500
N_IMAGES = 1000

NASTY = [None, True, 0, -1, 1e308, -1e-308, int("9" * 400), "", "x", "\x00", "\ud800", "\n",
         "a" * 300, [], {}, [1, 2], [[1, 2, 3]] * 3, [float(i) for i in range(3)], "NaN",
         "1e400", [[[[[]]]]], {"a": {"b": {"c": []}}}, 2**63, -(2**63) - 1, 1.5, "../x",
         "index.html", ".inputs", "\u00e9" * 80, ["1", "2", "3"], [True, False, True]]


def _nasty(rng):
    return copy.deepcopy(NASTY[int(rng.integers(len(NASTY)))])


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


def _mutate(doc, rng):
    paths = [p for p in _paths(doc) if p]
    for _ in range(int(rng.integers(1, 4))):
        path = paths[int(rng.integers(len(paths)))]
        parent = doc
        try:
            for k in path[:-1]:
                parent = parent[k]
            what = rng.random()
            if what < 0.15 and isinstance(parent, dict):
                parent.pop(path[-1], None)
            elif what < 0.25 and isinstance(parent, dict):
                parent[f"extra{int(rng.integers(9))}"] = _nasty(rng)
            elif what < 0.4:
                old = parent[path[-1]]
                if isinstance(old, int | float) and not isinstance(old, bool):
                    parent[path[-1]] = old * float(rng.choice([-1, 0, 1e-9, 1e9, 1.0001]))
                else:
                    parent[path[-1]] = _nasty(rng)
            else:
                parent[path[-1]] = _nasty(rng)
        except (KeyError, IndexError, TypeError):
            continue
    return doc


def _sidecar_text(rng) -> str:
    doc = _mutate(json.loads(json.dumps(SIDECAR)), rng)
    text = json.dumps(doc, allow_nan=True)
    r = rng.random()
    if r < 0.05:
        text = text[: int(rng.integers(len(text)))]  # cut short
    elif r < 0.08:
        text = "[" * int(rng.integers(500, 50_000)) + text
    elif r < 0.1:
        text = text.replace("1850.0", "NaN").replace("5.0", "Infinity")
    return text


@pytest.mark.filterwarnings("error::RuntimeWarning")  # a warning is a second line
def test_fuzz_sidecars(tmp_path):
    rng = np.random.default_rng(SEED)
    t0 = time.perf_counter()
    taken = 0
    for i in range(N_SIDECARS):
        path = tmp_path / f"s{i}.json"
        text = _sidecar_text(rng)
        path.write_bytes(text.encode("utf-8", "surrogatepass"))
        try:
            sc = load_sidecar(path)
        except InputError as exc:
            assert str(exc).startswith(str(path)) and "\n" not in str(exc), str(exc)
            continue
        taken += 1
        assert image_id_problem(sc.image_id) == ""
        assert np.all(np.isfinite(sc.prior.position_km)) and sc.prior.position_sigma_km > 0
        assert math.isfinite(sc.prior.attitude_sigma_deg)
        assert abs(np.linalg.norm(sc.sun_direction) - 1) < 1e-9
    assert 0 < taken < N_SIDECARS  # the generator makes both kinds
    assert time.perf_counter() - t0 < 30


def _damaged(data: bytes, rng) -> bytes:
    b = bytearray(data)
    r = rng.random()
    if r < 0.3:
        return bytes(b[: int(rng.integers(1, len(b)))])
    if r < 0.6:
        for _ in range(int(rng.integers(1, 8))):
            b[int(rng.integers(len(b)))] = int(rng.integers(256))
        return bytes(b)
    if r < 0.8 and data[:4] == b"\x89PNG":  # a well-formed PNG stating a hostile size
        w, h = (int(x) for x in rng.choice([0, 1, 7, 2**16, 2**31 - 1], 2))
        ihdr = struct.pack(">IIBBBBB", w, h, 8, int(rng.choice([0, 2, 3, 4, 6])), 0, 0, 0)
        chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(
            ">I", zlib.crc32(b"IHDR" + ihdr))
        return bytes(b[:8]) + chunk + bytes(b[33:])
    return bytes(b) + bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_fuzz_images(tmp_path):
    rng = np.random.default_rng(SEED + 1)
    png, tif = tmp_path / "ok.png", tmp_path / "ok.tif"
    write_png(png, (rng.random((24, 32)) * 255).astype(np.uint8))
    write_tiff(tif, rng.random((24, 32)).astype(np.float32))
    sources = [png.read_bytes(), tif.read_bytes()]
    t0 = time.perf_counter()
    taken = 0
    for i in range(N_IMAGES):
        src = sources[i % 2]
        path = tmp_path / f"d{i}{'.png' if i % 2 == 0 else '.tif'}"
        path.write_bytes(_damaged(src, rng))
        try:
            img, _ = read_image(path, max_megapixels=64)
        except InputError as exc:
            assert str(exc).startswith(str(path)) and "\n" not in str(exc), str(exc)
            continue
        taken += 1
        assert img.ndim == 2 and img.dtype == np.float32 and not np.isinf(img).any()
    assert taken > 0
    assert time.perf_counter() - t0 < 30
