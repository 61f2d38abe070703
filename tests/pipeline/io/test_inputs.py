"""Expanding what the user names into images."""

from __future__ import annotations

import tarfile
import zipfile

import pytest

from pipeline.core.errors import InputError
from pipeline.io.inputs import expand_inputs


@pytest.fixture()
def folder(tmp_path):
    d = tmp_path / "imgs"
    (d / "sub").mkdir(parents=True)
    for name in ("a.png", "b.tif", "sub/c.cub", "d.json", "README.md", "e.LBL", "e.IMG"):
        (d / name).write_bytes(b"x")
    return d


def test_directory_recurses_and_takes_images_only(folder):
    names = [p.relative_to(folder).as_posix() for p in expand_inputs([folder])]
    assert names == ["a.png", "b.tif", "e.LBL", "sub/c.cub"]


def test_list_file_glob_and_no_repeats(folder, tmp_path):
    lst = tmp_path / "list.txt"
    lst.write_text("# images\nimgs/a.png\n\nimgs/b.tif  # second\n")
    got = expand_inputs([lst, str(folder / "*.png"), folder / "a.png"])
    assert [p.name for p in got] == ["a.png", "b.tif"]
    with pytest.raises(InputError, match="pattern matches no file"):
        expand_inputs([str(folder / "*.jpg")])
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n")
    with pytest.raises(InputError, match="names no images"):
        expand_inputs([empty])


def test_archives_unpack_once(folder, tmp_path):
    tar = tmp_path / "a.tar.gz"
    with tarfile.open(tar, "w:gz") as tf:
        tf.add(folder / "a.png", arcname="x/a.png")
    zp = tmp_path / "b.zip"
    with zipfile.ZipFile(zp, "w") as zf:
        zf.write(folder / "b.tif", arcname="b.tif")
    unpack = tmp_path / "unpacked"
    got = expand_inputs([tar, zp], unpack_dir=unpack)
    assert [p.name for p in got] == ["a.png", "b.tif"]
    assert expand_inputs([tar], unpack_dir=unpack) == got[:1]
    evil = tmp_path / "evil.zip"
    with zipfile.ZipFile(evil, "w") as zf:
        zf.writestr("../escape.png", b"x")
    with pytest.raises(InputError, match="unsafe"):
        expand_inputs([evil], unpack_dir=unpack)
    assert not (tmp_path / "escape.png").exists()
    bad = tmp_path / "bad.tar"
    bad.write_bytes(b"not a tar")
    with pytest.raises(InputError, match="unreadable archive"):
        expand_inputs([bad], unpack_dir=unpack)
    # a .tar.gz that is not one: tarfile's message names each compression on its own line
    bad_gz = tmp_path / "bad.tar.gz"
    bad_gz.write_bytes(b"hi\n")
    with pytest.raises(InputError, match=r"unreadable archive \(not a tar file") as info:
        expand_inputs([bad_gz], unpack_dir=unpack)
    assert "\n" not in str(info.value)
