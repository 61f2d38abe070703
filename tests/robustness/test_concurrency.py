"""Processes working beside each other (issue 27, 5): the triad index cache, workers of a
killed batch, a locked batch index, archives unpacked twice at once."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import tarfile
import threading
import time
from pathlib import Path

import pytest

from pipeline.io.inputs import unpack_archive
from pipeline.run.batch_index import open_index, read_index, write_row
from tests.pipeline.toy_data import make_archive

REPO = Path(__file__).resolve().parents[2]

SAVE_MANY = """
import sys
import numpy as np
from pipeline.identify.triad_index import build_triad_index, load_index, save_index
rng = np.random.default_rng(0)
lat, lon = rng.uniform(-0.3, 0.3, 400), rng.uniform(-0.3, 0.3, 400)
xyz = 1737.4 * np.column_stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon),
                                np.sin(lat)])
index = build_triad_index(xyz, rng.uniform(5, 40, 400))
for _ in range(int(sys.argv[2])):
    save_index(index, sys.argv[1])
    load_index(sys.argv[1])
print("ok")
"""


def test_two_processes_writing_one_triad_index_cache(tmp_path):
    path = tmp_path / "_cache" / "triad_index" / "v1-abc.npz"
    procs = [subprocess.Popen([sys.executable, "-c", SAVE_MANY, str(path), "40"], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = [p.communicate(timeout=300) for p in procs]
    for proc, (out, err) in zip(procs, results, strict=True):
        assert proc.returncode == 0 and out.strip() == "ok", err[-2000:]
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary file left


def _children(pid: int) -> set[int]:
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.add(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_workers_die_with_their_killed_driver(tmp_path, toy_workers):
    make_archive(tmp_path / "in", 4)
    out = tmp_path / "out"
    code = ("import sys; from pathlib import Path; from pipeline.run.batch import run_batch; "
            "run_batch(sorted(Path(sys.argv[1]).glob('*.png')), out=sys.argv[2], jobs=2, "
            f"stages_ref={toy_workers!r}, show_progress=False, reports=False, "
            "overrides=['detect.sleep_s=30'])")
    driver = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "in"), str(out)],
                              cwd=REPO)
    workers: set[int] = set()
    deadline = time.time() + 60
    while time.time() < deadline:  # both workers inside detect (its partial file written)
        if len(list(out.glob("*/02_detect/.tmp-*/partial.txt"))) >= 2:
            workers = {int(p.parent.name.split("-")[1])
                       for p in out.glob("*/02_detect/.tmp-*/partial.txt")}
            break
        time.sleep(0.1)
    assert len(workers) == 2 and workers <= _children(driver.pid)
    driver.send_signal(signal.SIGKILL)
    driver.wait(10)
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    left = [w for w in workers if _alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, "workers outlived their driver"


def test_index_writer_waits_for_another_connection_then_records(tmp_path):
    path = tmp_path / "index.sqlite"
    con = open_index(path, timeout_s=0.05)
    other = sqlite3.connect(path, check_same_thread=False)
    other.execute("BEGIN EXCLUSIVE")  # a viewer holding the index
    release = threading.Timer(1.0, other.rollback)
    release.start()
    t0 = time.monotonic()
    write_row(con, {"input_path": "/a.png", "image_id": "a", "status": "fixed"})
    assert time.monotonic() - t0 >= 0.9
    release.join()
    assert [r["image_id"] for r in read_index(path)] == ["a"]
    other.execute("BEGIN EXCLUSIVE")
    with pytest.raises(sqlite3.OperationalError, match="locked"):
        write_row(con, {"input_path": "/b.png", "image_id": "b"}, retry_s=0.3)
    other.rollback()


def test_two_unpackers_of_one_archive_and_stale_folders(tmp_path):
    src = make_archive(tmp_path / "in", 3)
    archive = tmp_path / "a.tar"
    with tarfile.open(archive, "w") as tf:
        for p in src:
            tf.add(p, arcname=p.name)
            tf.add(p.with_suffix(".json"), arcname=p.with_suffix(".json").name)
    into = tmp_path / "un"
    into.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    import hashlib

    digest = hashlib.sha256(archive.read_bytes()).hexdigest()[:12]
    stale = into / f".a.tar-{digest}.tmp-{dead.pid}-0000"
    (stale / "sub").mkdir(parents=True)
    (stale / "sub" / "f.png").write_bytes(b"x")
    code = ("import sys; from pathlib import Path; from pipeline.io.inputs import "
            "unpack_archive; print(unpack_archive(Path(sys.argv[1]), Path(sys.argv[2])))")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(archive), str(into)], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [e for _, e in outs]
    assert len({o.strip() for o, _ in outs}) == 1
    assert sorted(p.name for p in into.iterdir()) == [f"a.tar-{digest}"]
    target = unpack_archive(archive, into)
    assert sorted(p.name for p in target.iterdir() if not p.name.startswith(".")) == sorted(
        n for p in src for n in (p.name, p.with_suffix(".json").name))


def test_an_image_whose_report_was_not_written_is_redone(tmp_path, toy_workers):
    from pipeline.run.batch import run_batch

    images = make_archive(tmp_path / "in", 2)
    out = tmp_path / "out"
    run_batch(images, out=out, stages_ref=toy_workers, show_progress=False)
    (out / "IMG-000" / "report.html").unlink()  # as a full disk leaves it
    again = run_batch(images, out=out, stages_ref=toy_workers, show_progress=False)
    assert again.skipped == 1 and again.counts == {"fixed": 2}
    assert (out / "IMG-000" / "report.html").is_file()
    third = run_batch(images, out=out, stages_ref=toy_workers, show_progress=False)
    assert third.skipped == 2
