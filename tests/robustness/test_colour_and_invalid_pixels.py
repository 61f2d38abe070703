"""Images read as a viewer shows them (issue 27, 6): palette PNGs through their palette,
RGB/RGBA and 3-band TIFFs as luminance, other band layouts refused, infinite samples invalid.

The oracle for the grey values is Pillow's ``convert("L")`` (ITU-R BT.601 luma, rounded to
integers), independent of the reader under test.
"""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from PIL import Image

from pipeline.core.errors import InputError
from pipeline.io.imageio import LUMA_WEIGHTS, read_image, write_tiff

RNG = np.random.default_rng(27)


def test_palette_png_is_read_through_its_palette(tmp_path):
    index = RNG.integers(0, 256, (40, 50), dtype=np.uint8)
    img = Image.fromarray(index, mode="P")
    palette = np.stack([255 - np.arange(256)] * 3, axis=1)  # an inverting grey palette
    palette[7] = (200, 30, 90)  # and one colour
    img.putpalette(palette.astype(np.uint8).ravel().tolist())
    path = tmp_path / "p.png"
    img.save(path)
    got, _ = read_image(path)
    shown = np.asarray(img.convert("RGB").convert("L"), dtype=float)
    assert np.max(np.abs(got - shown)) <= 0.5
    assert got[index == 0].min() == 255.0  # not the raw index
    raw, _ = read_image(path, band=1)
    assert np.array_equal(raw, index.astype(np.float32))


@pytest.mark.parametrize("mode", ["RGB", "RGBA", "LA"])
def test_colour_pngs_are_read_as_luminance(tmp_path, mode):
    bands = {"RGB": 3, "RGBA": 4, "LA": 2}[mode]
    arr = RNG.integers(0, 256, (30, 20, bands), dtype=np.uint8)
    if bands in (2, 4):
        arr[..., -1] = 255
        arr[3, 4, -1] = 0  # transparent: no measurement
    path = tmp_path / f"c-{mode}.png"
    Image.fromarray(arr, mode=mode).save(path)
    got, _ = read_image(path)
    shown = np.asarray(Image.open(path).convert("L"), dtype=float)
    finite = np.isfinite(got)
    assert np.max(np.abs(got[finite] - shown[finite])) <= 0.5
    if bands in (2, 4):
        assert np.isnan(got[3, 4]) and finite.sum() == got.size - 1
    else:
        assert finite.all()


def test_three_band_tiff_is_luminance_and_five_bands_are_refused(tmp_path):
    arr = RNG.random((3, 16, 12)).astype(np.float32) * 1000
    write_tiff(tmp_path / "t3.tif", arr)
    got, _ = read_image(tmp_path / "t3.tif")
    want = np.tensordot(np.array(LUMA_WEIGHTS), arr.astype(float), axes=1)
    assert np.allclose(got, want, rtol=1e-5)
    write_tiff(tmp_path / "t5.tif", np.concatenate([arr, arr[:2]]))
    with pytest.raises(InputError, match="has 5 bands"):
        read_image(tmp_path / "t5.tif")
    assert read_image(tmp_path / "t5.tif", band=5)[0].shape == (16, 12)
    write_tiff(tmp_path / "t2.tif", arr[:2])  # two bands, the second not alpha
    with pytest.raises(InputError, match="has 2 bands"):
        read_image(tmp_path / "t2.tif")


def test_an_infinite_sample_is_invalid(tmp_path, recwarn):
    arr = RNG.random((16, 12)).astype(np.float32)
    arr[2, 3], arr[5, 6] = np.inf, -np.inf
    write_tiff(tmp_path / "inf.tif", arr)
    got, _ = read_image(tmp_path / "inf.tif")
    assert np.isnan(got[2, 3]) and np.isnan(got[5, 6])
    assert np.isfinite(got).sum() == got.size - 2
    with rasterio.open(tmp_path / "inf.tif") as src:  # the file does hold the infinities
        assert np.isinf(src.read(1)).sum() == 2
