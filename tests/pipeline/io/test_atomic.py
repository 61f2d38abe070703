"""Atomic writes: all or nothing."""

from __future__ import annotations

import stat

import pytest

from pipeline.io.atomic import atomic_write


def test_complete_write_replaces_and_is_readable(tmp_path):
    target = tmp_path / "sub" / "a.csv"
    with atomic_write(target, newline="") as fh:
        fh.write("x,y\n")
    assert target.read_text() == "x,y\n"
    assert stat.S_IMODE(target.stat().st_mode) == 0o644
    assert [p.name for p in target.parent.iterdir()] == ["a.csv"]


def test_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(target) as fh:
        fh.write("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
    with pytest.raises(ValueError):
        with atomic_write(target, "a"):
            pass


def test_a_folder_or_a_file_in_the_way_is_an_input_error(tmp_path):
    from pipeline.core.errors import InputError
    (tmp_path / "d").mkdir()
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="is a folder"), atomic_write(tmp_path / "d"):
        pass
    with pytest.raises(InputError, match="is a file, not a folder"):
        with atomic_write(tmp_path / "f" / "a.txt"):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "f"]
    assert list((tmp_path / "d").iterdir()) == []
