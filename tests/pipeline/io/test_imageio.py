"""Image reading through rasterio/GDAL, in every format the pipeline takes."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.io.imageio import read_image, stretch_u8, write_png, write_tiff


def test_png_tiff_pgm_round_trip(tmp_path):
    img = (np.arange(48 * 64) % 251).reshape(48, 64).astype(np.uint8)
    write_png(tmp_path / "a.png", img)
    write_tiff(tmp_path / "a.tif", img.astype(np.uint16) * 16)
    pgm = tmp_path / "a.pgm"
    pgm.write_bytes(b"P5\n64 48\n255\n" + img.tobytes())
    for name, scale in (("a.png", 1), ("a.tif", 16), ("a.pgm", 1)):
        arr, profile = read_image(tmp_path / name)
        assert arr.dtype == np.float32 and arr.shape == (48, 64)
        np.testing.assert_array_equal(arr, img.astype(np.float32) * scale)
    assert read_image(tmp_path / "a.tif")[1]["bits"] == 16


def test_png_colour_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    for channels in (3, 4):
        img = rng.integers(0, 256, (20, 30, channels), dtype=np.uint8)
        img[:, :, 3:] = 255  # (an alpha of 0 reads as nodata)
        write_png(tmp_path / "c.png", img)
        for band in range(channels):  # band k + 1 is channel k (R, G, B, A)
            arr, profile = read_image(tmp_path / "c.png", band=band + 1)
            assert profile["count"] == channels
            np.testing.assert_array_equal(arr, img[:, :, band].astype(np.float32))
    with pytest.raises(ValueError, match="uint8"):
        write_png(tmp_path / "c.png", np.zeros((4, 4)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.png"]  # no temporary left


def test_nodata_becomes_nan(tmp_path):
    img = np.ones((8, 8), np.float32)
    img[2, 3] = -9999
    write_tiff(tmp_path / "n.tif", img, nodata=-9999)
    arr, _ = read_image(tmp_path / "n.tif")
    assert np.isnan(arr[2, 3]) and np.isfinite(arr).sum() == 63


@pytest.mark.parametrize("make, match", [
    (lambda p: None, "image not found"),
    (lambda p: p.write_bytes(b"not an image at all"), "unreadable image"),
    (lambda p: p.write_bytes(b""), "unreadable image"),
])
def test_bad_files(tmp_path, make, match):
    p = tmp_path / "bad.png"
    make(p)
    with pytest.raises(InputError, match=match):
        read_image(p)


def test_truncated_png_and_tiff(tmp_path):
    rng = np.random.default_rng(1)
    img = (rng.random((200, 200)) * 255).astype(np.uint8)
    write_png(tmp_path / "a.png", img)
    write_tiff(tmp_path / "a.tif", img)
    for name in ("a.png", "a.tif"):
        data = (tmp_path / name).read_bytes()
        (tmp_path / f"cut_{name}").write_bytes(data[: len(data) // 2])
        with pytest.raises(InputError):
            read_image(tmp_path / f"cut_{name}")


def test_real_formats(shared_data):
    """ISIS3 cube, PDS3 label, PGM and PNG of the real data read with the right shapes."""
    cases = {
        "images/apollo15_metric/AS15-M-0297_crop.cub": (500, 500),
        "images/apollo15_metric/AS15-M-0297_SML.png": (1012, 1012),
        "images/kaguya/kaguya_intensity.pgm": (1000, 1000),
        "dem/LDEM_4.LBL": (720, 1440),
    }
    for rel, shape in cases.items():
        arr, profile = read_image(shared_data / rel)
        assert arr.shape == shape, rel
        assert np.isfinite(arr).mean() > 0.5, rel


def test_stretch_u8_maps_the_percentiles_of_the_valid_pixels():
    img = np.linspace(0.0, 1.0, 101 * 11).reshape(11, 101)
    img[0, 0] = np.nan
    out = stretch_u8(img, percentiles=(10.0, 90.0))
    assert out.dtype == np.uint8 and out.shape == img.shape
    vals = img[np.isfinite(img)]
    lo, hi = np.percentile(vals, [10, 90])
    np.testing.assert_allclose(out[5, 50], (img[5, 50] - lo) / (hi - lo) * 255, atol=1)
    assert out[0, 0] == 0 and out[-1, -1] == 255 and (out == 0).sum() > 100
    valid = np.zeros(img.shape, bool)
    valid[:2] = True  # percentiles over the two top (darkest) rows only: the rest saturates
    assert (stretch_u8(img, valid)[3:] == 255).all()
    assert not stretch_u8(np.full((4, 4), np.nan)).any()
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        stretch_u8(np.zeros((2, 3, 3)))
