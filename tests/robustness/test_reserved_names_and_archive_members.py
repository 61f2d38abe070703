"""Names that would collide with a batch's own files, and archive members that would leave
their folder or point elsewhere, are refused (issue 27, 7; docs/batch.md)."""

from __future__ import annotations

import io
import json
import stat
import tarfile
import zipfile

import pytest

from pipeline.core.errors import InputError
from pipeline.io.inputs import unpack_archive
from pipeline.io.sidecar import load_sidecar
from pipeline.run.batch import run_batch
from pipeline.run.batch_index import read_index
from tests.pipeline.toy_data import SIDECAR, make_archive


@pytest.mark.parametrize("image_id", ["index.html", "index.sqlite", ".inputs", "_cache",
                                      "INDEX.HTML", "index.sqlite-wal", ".hidden"])
def test_reserved_image_ids_are_refused(tmp_path, image_id):
    doc = json.loads(json.dumps(SIDECAR))
    doc["image_id"] = image_id
    path = tmp_path / "s.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="key 'image_id'"):
        load_sidecar(path)


def test_a_batch_with_a_reserved_id_keeps_its_index_and_report(tmp_path, toy_workers):
    images = make_archive(tmp_path / "in", 2)
    doc = json.loads(images[1].with_suffix(".json").read_text())
    doc["image_id"] = "index.html"
    images[1].with_suffix(".json").write_text(json.dumps(doc))
    out = tmp_path / "out"
    summary = run_batch(images, out=out, stages_ref=toy_workers, show_progress=False)
    assert summary.counts == {"fixed": 1, "bad_input": 1}
    assert (out / "index.html").is_file() and not (out / "index.html").is_dir()
    assert "reserved" in {r["status"]: r["reason"] for r in read_index(out / "index.sqlite")
                          }["bad_input"]


def _tar(path, members):
    with tarfile.open(path, "w") as tf:
        for info, data in members:
            tf.addfile(info, io.BytesIO(data) if data is not None else None)
    return path


def _file(name, data=b"x"):
    info = tarfile.TarInfo(name)
    info.size = len(data)
    return info, data


def _link(name, target, kind):
    info = tarfile.TarInfo(name)
    info.type, info.linkname = kind, target
    return info, None


@pytest.mark.parametrize("members, words", [
    ([_file("/abs/a.png")], "unsafe"),
    ([_file("../up.png")], "unsafe"),
    ([_file("a.png"), _link("b.png", "a.png", tarfile.SYMTYPE)], "is a symbolic link"),
    ([_file("a.png"), _link("b.png", "a.png", tarfile.LNKTYPE)], "is a hard link"),
    ([_link("b.png", "/etc/passwd", tarfile.SYMTYPE)], "is a symbolic link"),
    ([(tarfile.TarInfo("fifo"), None)], "special file"),
])
def test_tar_members_refused(tmp_path, members, words):
    if members[0][0].name == "fifo":
        members[0][0].type = tarfile.FIFOTYPE
    archive = _tar(tmp_path / "a.tar", members)
    with pytest.raises(InputError, match=words):
        unpack_archive(archive, tmp_path / "un")
    assert not any(p.is_file() or p.is_symlink() for p in (tmp_path / "un").rglob("*"))


@pytest.mark.parametrize("name, mode, words", [
    ("/abs.png", 0o644 | stat.S_IFREG, "unsafe"),
    ("../up.png", 0o644 | stat.S_IFREG, "unsafe"),
    ("link.png", 0o777 | stat.S_IFLNK, "is a symbolic link"),
])
def test_zip_members_refused(tmp_path, name, mode, words):
    archive = tmp_path / "a.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        info = zipfile.ZipInfo(name)
        info.external_attr = mode << 16
        zf.writestr(info, "a.png")
    with pytest.raises(InputError, match=words):
        unpack_archive(archive, tmp_path / "un")
    assert not any(p.is_file() or p.is_symlink() for p in (tmp_path / "un").rglob("*"))


def test_a_plain_archive_is_unpacked(tmp_path):
    archive = _tar(tmp_path / "a.tar", [_file("sub/a.png", b"abc")])
    target = unpack_archive(archive, tmp_path / "un")
    assert (target / "sub" / "a.png").read_bytes() == b"abc"
