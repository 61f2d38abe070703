"""A batch against a real Dask scheduler and two workers, each its own process on 127.0.0.1,
one worker killed midway (issue 27, 8): the same index as a local run, nothing lost."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pipeline.run.batch import run_batch
from pipeline.run.batch_index import read_index
from tests.pipeline.toy_data import make_archive

DASK = Path(sys.executable).with_name("dask")
STABLE = ("input_path", "image_id", "status", "reason", "stages", "input_key")
pytestmark = pytest.mark.skipif(not DASK.is_file(), reason="the dask command is not installed")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stable(rows):
    return [{k: r[k] for k in STABLE} for r in rows]


@pytest.mark.slow
def test_batch_on_a_scheduler_and_two_worker_processes_one_killed(tmp_path, toy_workers):
    images = make_archive(tmp_path / "in", 6)
    overrides = ["detect.sleep_s=1.0"]
    ref = run_batch(images, out=tmp_path / "ref", stages_ref=toy_workers, show_progress=False,
                    reports=False, overrides=overrides)
    assert ref.counts == {"fixed": 6}

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ)
    procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port",
                               str(port), "--no-dashboard"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for i in range(2):
            procs.append(subprocess.Popen(
                [str(DASK), "worker", address, "--nthreads", "1", "--no-nanny",
                 "--no-dashboard", "--name", f"w{i}", "--local-directory",
                 str(tmp_path / f"w{i}")], env=env, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
        out = tmp_path / "out"
        killed = []

        def kill_one_midway():  # the first worker, once it holds an image inside detect
            deadline = time.time() + 120
            while time.time() < deadline:
                busy = {int(p.parent.name.split("-")[1])
                        for p in out.glob("*/02_detect/.tmp-*/partial.txt")}
                if procs[1].pid in busy and (out / "index.sqlite").is_file() \
                        and read_index(out / "index.sqlite"):
                    os.kill(procs[1].pid, signal.SIGKILL)
                    killed.append(procs[1].pid)
                    return
                time.sleep(0.05)

        killer = threading.Thread(target=kill_one_midway)
        killer.start()
        summary = run_batch(images, out=out, dask=address, stages_ref=toy_workers,
                            show_progress=False, reports=False, overrides=overrides)
        killer.join()
        assert killed, "the first worker never held an image midway"
        assert summary.counts == {"fixed": 6} and summary.exit_status == 0
        got = read_index(out / "index.sqlite")
        want = read_index(tmp_path / "ref" / "index.sqlite")
        assert _stable(got) == _stable(want)
        for image in images:  # the killed worker's computation left no second version
            for stage_dir in (out / image.stem).glob("0*_*"):
                assert len([d for d in stage_dir.iterdir() if d.name.startswith("v")]) == 1
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        shutil.rmtree(tmp_path / "out", ignore_errors=True)
