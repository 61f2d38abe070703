"""Batch runs: isolation of bad images, the SQLite index, resuming, process pool and Dask."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.run.batch import run_batch
from pipeline.run.batch_index import read_index
from tests.pipeline.toy_data import make_archive

HERE = Path(__file__).resolve().parents[1]
STAGES = "toy_stages:TOY_STAGES"
STABLE = ("input_path", "image_id", "status", "reason", "stages", "input_key")


@pytest.fixture(autouse=True)
def _workers_find_toy_stages(monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))


def stable(rows):
    return [{k: r[k] for k in STABLE} for r in rows]


def test_batch_isolates_bad_images_and_resumes(tmp_path):
    images = make_archive(tmp_path / "in", 6, broken=(2,))
    images[4].with_suffix(".json").write_text("{}")
    out = tmp_path / "out"
    summary = run_batch(images, out=out, jobs=2, stages_ref=STAGES, show_progress=False)
    assert summary.counts == {"fixed": 4, "bad_input": 2}
    assert (out / "index.html").is_file() and (out / "IMG-000" / "report.html").is_file()
    assert summary.exit_status == 2
    rows = {Path(r["input_path"]).name: r for r in read_index(out / "index.sqlite")}
    assert len(rows) == 6
    assert "truncated PNG" in rows["IMG-002.png"]["reason"]
    assert "missing key 'schema'" in rows["IMG-004.png"]["reason"]
    assert rows["IMG-000.png"]["status"] == "fixed" and rows["IMG-000.png"]["attempts"] == 1
    again = run_batch(
        images, out=out, jobs=2, stages_ref=STAGES, show_progress=False, reports=False
    )
    assert again.skipped == 6 and again.counts == summary.counts


def test_changed_config_redoes_images(tmp_path):
    images = make_archive(tmp_path / "in", 2)
    out = tmp_path / "out"
    run_batch(images, out=out, stages_ref=STAGES, show_progress=False, reports=False)
    again = run_batch(
        images, out=out, overrides=["detect.threshold=0.9"], stages_ref=STAGES, show_progress=False
    )
    assert again.skipped == 0 and again.counts == {"fixed": 2}


def test_dead_worker_is_retried_in_a_new_pool(tmp_path):
    images = make_archive(tmp_path / "in", 3)
    out = tmp_path / "out"
    marker = tmp_path / "died"
    summary = run_batch(
        images,
        out=out,
        jobs=2,
        stages_ref=STAGES,
        show_progress=False,
        reports=False,
        overrides=[f"detect.die_once_marker={marker}"],
    )
    assert marker.exists()
    assert summary.counts == {"fixed": 3} and summary.exit_status == 0
    rows = read_index(out / "index.sqlite")
    assert max(r["attempts"] for r in rows) == 2


def test_kill_batch_midway_then_rerun_gives_same_index(tmp_path):
    images = make_archive(tmp_path / "in", 6)
    ref = run_batch(
        images,
        out=tmp_path / "ref",
        stages_ref=STAGES,
        show_progress=False,
        reports=False,
        overrides=["detect.sleep_s=0.3"],
    )
    assert ref.counts == {"fixed": 6}
    out = tmp_path / "out"
    code = (
        "import sys; from pathlib import Path; from pipeline.run.batch import run_batch; "
        "run_batch(sorted(Path(sys.argv[1]).glob('*.png')), out=sys.argv[2], "
        f"stages_ref={STAGES!r}, show_progress=False, reports=False, "
        "overrides=['detect.sleep_s=0.3'])"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path / "in"), str(out)], start_new_session=True
    )
    deadline = time.time() + 60
    while time.time() < deadline:
        if (out / "index.sqlite").exists() and len(read_index(out / "index.sqlite")) >= 2:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)
    partial = read_index(out / "index.sqlite")
    assert 2 <= len(partial) < 6
    resumed = run_batch(
        images,
        out=out,
        stages_ref=STAGES,
        show_progress=False,
        reports=False,
        overrides=["detect.sleep_s=0.3"],
    )
    assert resumed.skipped == len(partial) and resumed.counts == {"fixed": 6}
    got = stable(read_index(out / "index.sqlite"))
    want = stable(read_index(tmp_path / "ref" / "index.sqlite"))
    assert [r["stages"] for r in got] == [r["stages"] for r in want]
    assert [r["status"] for r in got] == [r["status"] for r in want]
    for image in images:  # every stage computed once: one version directory each
        for stage_dir in (out / image.stem).glob("0*_*"):
            assert len([d for d in stage_dir.iterdir() if d.name.startswith("v")]) == 1


@pytest.mark.slow
def test_dask_local_cluster_survives_a_killed_worker(tmp_path):
    images = make_archive(tmp_path / "in", 4)
    out = tmp_path / "out"
    marker = tmp_path / "died"
    summary = run_batch(
        images,
        out=out,
        dask="local:2",
        stages_ref=STAGES,
        show_progress=False,
        overrides=[f"detect.die_once_marker={marker}"],
    )
    assert marker.exists()
    assert summary.counts == {"fixed": 4}
    rows = read_index(out / "index.sqlite")
    assert len(rows) == 4 and {r["attempts"] for r in rows} == {1}
    shutil.rmtree(out)


def test_a_damaged_footprint_leaves_that_image_off_the_batch_map(tmp_path):
    from pipeline.run.report import write_batch_report

    images = make_archive(tmp_path / "in", 2)
    out = tmp_path / "out"
    run_batch(images, out=out, jobs=1, stages_ref=STAGES, show_progress=False)
    (out / "IMG-000" / "footprint.json").write_text("{broken")
    page = write_batch_report(out)
    assert page == out / "index.html" and "IMG-000" in page.read_text()


def test_a_dask_scheduler_that_does_not_answer_writes_nothing(tmp_path, monkeypatch):
    from pipeline.core.errors import InputError
    from pipeline.run import batch

    class NoScheduler:
        def __init__(self, address, timeout):
            raise OSError(f"Timed out trying to connect to {address}")

    monkeypatch.setattr("distributed.Client", NoScheduler)
    images = make_archive(tmp_path / "in", 1)
    with pytest.raises(InputError, match="no scheduler answers"):
        batch.run_batch(images, out=tmp_path / "out", dask="tcp://127.0.0.1:1",
                        stages_ref=STAGES, show_progress=False)
    assert not (tmp_path / "out").exists()


def test_no_more_local_workers_than_images(tmp_path, monkeypatch):
    from pipeline.run import batch

    asked = []
    real = batch.make_executor

    def recording(jobs, dask):
        asked.append(jobs)
        return real(jobs, dask)

    monkeypatch.setattr(batch, "make_executor", recording)
    images = make_archive(tmp_path / "in", 2)
    summary = batch.run_batch(images, out=tmp_path / "out", jobs=64, stages_ref=STAGES,
                              show_progress=False, reports=False)
    assert summary.counts == {"fixed": 2} and asked == [2]
