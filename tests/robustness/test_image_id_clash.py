"""Two inputs whose sidecars name one image_id are refused before any work (issue 27, 1)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pipeline.core.errors import InputError
from pipeline.run.batch import run_batch
from pipeline.run.batch_index import read_index
from tests.pipeline.toy_data import make_archive


def _same_id(images, image_id="CLASH"):
    for p in images:
        meta = p.with_suffix(".json")
        doc = json.loads(meta.read_text())
        doc["image_id"] = image_id
        meta.write_text(json.dumps(doc))


def test_batch_refuses_a_clash_naming_both_sidecars_and_writes_nothing(tmp_path, toy_workers):
    images = make_archive(tmp_path / "in", 3)
    _same_id(images[1:])
    out = tmp_path / "out"
    with pytest.raises(InputError) as err:
        run_batch(images, out=out, jobs=2, stages_ref=toy_workers, show_progress=False)
    msg = str(err.value)
    assert "'CLASH'" in msg and "IMG-001.json" in msg and "IMG-002.json" in msg
    assert not out.exists()


def test_a_clash_with_an_image_already_in_the_index_is_refused(tmp_path, toy_workers):
    first = make_archive(tmp_path / "a", 1)
    second = make_archive(tmp_path / "b", 1)  # another image, the same image_id IMG-000
    out = tmp_path / "out"
    summary = run_batch(first, out=out, stages_ref=toy_workers, show_progress=False,
                        reports=False)
    assert summary.counts == {"fixed": 1}
    before = (out / "IMG-000" / "fix.json").read_bytes()
    with pytest.raises(InputError, match="already in the batch index"):
        run_batch(second, out=out, stages_ref=toy_workers, show_progress=False, reports=False)
    assert (out / "IMG-000" / "fix.json").read_bytes() == before  # nothing computed is lost
    assert len(read_index(out / "index.sqlite")) == 1


def test_a_bad_sidecar_is_left_to_the_run_not_taken_for_a_clash(tmp_path, toy_workers):
    images = make_archive(tmp_path / "in", 2)
    images[1].with_suffix(".json").write_text("{")
    summary = run_batch(images, out=tmp_path / "out", stages_ref=toy_workers,
                        show_progress=False, reports=False)
    assert summary.counts == {"fixed": 1, "bad_input": 1}


def test_run_refuses_two_images_with_one_image_id(tmp_path):
    images = make_archive(tmp_path / "in", 2)
    _same_id(images)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", *map(str, images),
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "IMG-000.json" in lines[0] and "IMG-001.json" in lines[0]
    assert not out.exists()
