"""Reading line-scan and push-frame cubes: labels the tests write from the real ones."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.io.isis import read_linescan_camera, read_pushframe_camera

NAC = "images/lro_nac/M143947267L.cal.echo.crop.cub"
WAC = "images/lro_wac/M1181493219CE.vis.odd.reduced.cub"
LABEL_BYTES = 65536  # both cubes' attached labels (Object = Label, Bytes)


def _relabel(src, dst, *pairs):
    data = bytearray(src.read_bytes())
    head = bytes(data[:LABEL_BYTES])
    for old, new in pairs:
        assert len(old) == len(new) and head.count(old) >= 1
        head = head.replace(old, new)
    data[:LABEL_BYTES] = head
    dst.write_bytes(bytes(data))
    return dst


def test_nac_right_label_reads_its_own_keywords(shared_data, tmp_path):
    """A NACR label (the test's: NACL -> NACR, -85600 -> -85610 keys) reads the same model."""
    left = read_linescan_camera(shared_data / NAC)
    cube = _relabel(shared_data / NAC, tmp_path / "nacr.cub", (b"= NACL", b"= NACR"),
                    (b"-85600", b"-85610"))
    right = read_linescan_camera(cube)
    assert right.name.endswith("NACR")
    uv = np.array([[10.5, 20.5], [390.0, 333.0]])
    assert np.allclose(right.image_to_ground(uv), left.image_to_ground(uv), atol=1e-12)
    # with only the NAIF code changed, its keywords are missing: one line naming the key
    cube2 = _relabel(shared_data / NAC, tmp_path / "nacr2.cub",
                     (b"NaifFrameCode             = -85600",
                      b"NaifFrameCode             = -85610"))
    with pytest.raises(InputError, match="INS-85610_MULTIPLI_LINE_ERROR|INS-85610_"):
        read_linescan_camera(cube2)


def test_wrong_instrument_is_refused_by_each_reader(shared_data):
    with pytest.raises(InputError, match="not a line-scan camera"):
        read_linescan_camera(shared_data / WAC)
    with pytest.raises(InputError, match="not a push-frame camera"):
        read_pushframe_camera(shared_data / NAC)


def test_wac_flipped_framelets_are_refused(shared_data, tmp_path):
    cube = _relabel(shared_data / WAC, tmp_path / "flip.cub",
                    (b"DataFlipped               = No", b"DataFlipped              = Yes"))
    with pytest.raises(InputError, match="DataFlipped"):
        read_pushframe_camera(cube)


def test_wac_bands_follow_the_filter_table(shared_data):
    cam = read_pushframe_camera(shared_data / WAC)
    assert [b.name for b in cam.bands] == ["415 nm", "566 nm", "604 nm", "643 nm", "689 nm"]
    assert [b.first_line for b in cam.bands] == [703.0, 728.0, 754.0, 781.0, 806.0]
    # filter 415 nm is band id 3: IK -85621 - (7 + 3) = -85631, its focal length and origin
    assert cam.bands[0].detector.focal_length_mm == pytest.approx(5.9983909)
    assert cam.bands[0].detector.boresight_sample == pytest.approx(509.5696 + 1.0)
    assert cam.starting_sample == 161.0 and cam.framelet_rate_s == pytest.approx(1.109375)
