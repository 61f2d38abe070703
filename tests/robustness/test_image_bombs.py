"""Image and archive bombs are refused from their headers, in bounded memory (issue 27, 3).

Peak memory is measured in a fresh process, each bomb run through the command line as a user
would: the process's high-water mark less the pages of files it maps (see :data:`PEAK_MB`).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

from pipeline.core.errors import InputError
from pipeline.io import inputs
from pipeline.io.imageio import image_size, read_image
from tests.pipeline.toy_data import SIDECAR
from tests.robustness.bombs import png_bomb, tar_of_zeros

REPO = Path(__file__).resolve().parents[2]
MAX_RSS_MB = 300

#: The memory a process takes for itself, MB: its high-water mark (VmHWM, rather than
#: getrusage's ru_maxrss, which Linux carries over exec from the forking parent: a pytest
#: process that has grown to 900 MB gives every child 900 MB) less the pages of the files it
#: maps (RssFile: the shared libraries of numpy, OpenCV, GDAL..., 60-160 MB, more where the
#: kernel's fault-around maps more of a file that is in the page cache, e.g. a venv just
#: installed). Python code that prints it:
PEAK_MB = ("{k: int(v.split()[0]) for k, v in (ln.split(':', 1) for ln in "
           "open('/proc/self/status')) if k in ('VmHWM', 'RssFile')}")
PEAK_EXPR = f"(lambda s: (s['VmHWM'] - s['RssFile']) / 1024)({PEAK_MB})"
PEAK = f"""
import sys
from pipeline.cli.main import main
code = main(sys.argv[1:])
print("RSS_MB", {PEAK_EXPR}, "CODE", code)
"""


def cli_peak(*args: str) -> tuple[int, float, str]:
    """Exit status, peak RSS (MB) and stderr of ``selenofix ARGS`` in a fresh process."""
    proc = subprocess.run([sys.executable, "-c", PEAK, *args], capture_output=True, text=True,
                          timeout=300, cwd=REPO)
    tail = proc.stdout.split("RSS_MB")[-1].split()
    return int(tail[2]), float(tail[0]), proc.stderr


def _sidecar_for(img: Path, w: int, h: int) -> None:
    doc = json.loads(json.dumps(SIDECAR))
    doc["camera"].update(width=w, height=h, cx=w / 2, cy=h / 2)
    img.with_suffix(".json").write_text(json.dumps(doc))


@pytest.mark.parametrize("side, full", [(20000, True), (60000, False)])
def test_png_bomb_refused_from_its_header_in_bounded_memory(tmp_path, side, full):
    img = png_bomb(tmp_path / "bomb.png", side, side, full=full)
    _sidecar_for(img, side, side)
    assert img.stat().st_size < 2_000_000 and image_size(img) == (side, side, 1)
    out = tmp_path / "out"
    code, rss, err = cli_peak("run", str(img), "--out", str(out))
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert "bomb.png" in lines[0] and "correct.max_megapixels" in lines[0]
    assert "GiB of memory" in lines[0]
    assert rss < MAX_RSS_MB, rss
    assert not out.exists()


def test_read_image_refuses_over_the_limit_before_decoding(tmp_path):
    img = png_bomb(tmp_path / "b.png", 60000, 60000, full=False)  # decoding would fail
    with pytest.raises(InputError, match=r"60000 x 60000 px \(3600 Mpx\), over the limit"):
        read_image(img, max_megapixels=64)


def test_status_reads_the_header_only(tmp_path, monkeypatch):
    from pipeline.core.config import load_settings
    from pipeline.run import runner
    from pipeline.run.status import image_status
    from tests.pipeline.toy_data import make_archive
    from tests.pipeline.toy_stages import TOY_CONFIGS, TOY_STAGES

    settings = load_settings([], [], stage_configs=TOY_CONFIGS, default_file=None)
    image = make_archive(tmp_path / "in", 1)[0]
    result = runner.run_image(image, settings=settings, out_dir=tmp_path / "out",
                              stages=TOY_STAGES)

    def no_decode(*args, **kwargs):
        raise AssertionError("status decoded the image")

    monkeypatch.setattr(runner, "read_image", no_decode)
    rows = image_status(result.image_dir, stages=TOY_STAGES)
    assert [r["current"] for r in rows] == [True, True, True]


def test_archive_bomb_refused_by_its_ratio_before_unpacking(tmp_path):
    bomb = tar_of_zeros(tmp_path / "bomb.tar.gz", 301 * 1024**2)
    assert bomb.stat().st_size < 2_000_000
    out = tmp_path / "out"
    code, rss, err = cli_peak("batch", str(bomb), "--out", str(out), "--no-progress")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert "bomb.tar.gz" in lines[0] and "over the ratio" in lines[0]
    assert rss < MAX_RSS_MB, rss
    assert not any(p.is_file() for p in (out / ".inputs").rglob("*"))


def test_large_archive_digested_and_unpacked_in_bounded_memory(tmp_path):
    big = tar_of_zeros(tmp_path / "big.tar", 400 * 1024**2, mode="w", name="a.txt")
    code = ("import sys; from pathlib import Path; "
            "from pipeline.io.inputs import unpack_archive; "
            "d = unpack_archive(Path(sys.argv[1]), Path(sys.argv[2])); "
            f"print((d / 'a.txt').stat().st_size, {PEAK_EXPR})")
    proc = subprocess.run([sys.executable, "-c", code, str(big), str(tmp_path / "un")],
                          capture_output=True, text=True, timeout=300, cwd=REPO)
    size, rss = proc.stdout.split()
    assert int(size) == 400 * 1024**2
    assert float(rss) < MAX_RSS_MB, rss


def test_member_count_and_total_size_caps(tmp_path, monkeypatch):
    many = tmp_path / "many.zip"
    with zipfile.ZipFile(many, "w") as zf:
        for i in range(30):
            zf.writestr(f"f{i}.txt", "x")
    monkeypatch.setattr(inputs, "MAX_ARCHIVE_MEMBERS", 20)
    with pytest.raises(InputError, match="holds 30 members, over the 20 taken"):
        inputs.unpack_archive(many, tmp_path / "un")
    big = tar_of_zeros(tmp_path / "big.tar.gz", 3 * 1024**2)
    monkeypatch.setattr(inputs, "MAX_UNPACKED_BYTES", 1024**2)
    with pytest.raises(InputError, match="unpacks to 0.0 GiB, over"):
        inputs.unpack_archive(big, tmp_path / "un")
    assert not any(p.is_file() for p in (tmp_path / "un").rglob("*"))


def test_zip_member_longer_than_its_header_states_is_refused(tmp_path):
    z = tmp_path / "lies.zip"
    with zipfile.ZipFile(z, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("a.txt", b"0" * 100_000)
    data = bytearray(z.read_bytes())
    # the local header's and the central directory's uncompressed size: 100000 -> 10
    old, new = (100_000).to_bytes(4, "little"), (10).to_bytes(4, "little")
    assert data.count(old) == 2
    z.write_bytes(bytes(data).replace(old, new))
    with pytest.raises(InputError, match="a.txt"):  # cut at 10 bytes: then a CRC mismatch
        inputs.unpack_archive(z, tmp_path / "un")
    assert not any(p.is_file() for p in (tmp_path / "un").rglob("*"))


def test_tar_headers_are_checked(tmp_path):
    t = tar_of_zeros(tmp_path / "ok.tar", 10, mode="w", name="a.txt")
    assert tarfile.is_tarfile(t)
    assert (inputs.unpack_archive(t, tmp_path / "un") / "a.txt").stat().st_size == 10
