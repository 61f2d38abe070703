"""Bad input gives one line and exit 2, never a traceback; nothing computed is lost
(issue 27, 4)."""

from __future__ import annotations

import errno
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.core.config import load_settings
from pipeline.core.errors import ConfigError, InputError
from pipeline.io.sidecar import load_sidecar
from pipeline.run import runner
from pipeline.run.batch import run_batch
from pipeline.run.batch_index import read_index
from pipeline.run.registry import load_settings as load_stage_settings
from pipeline.run.status import image_status
from tests.pipeline.toy_data import SIDECAR, make_archive
from tests.pipeline.toy_stages import TOY_CONFIGS, TOY_STAGES

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "sample_images" / "AS15-M-0297.png"
HUGE = int("9" * 400)


def cli(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


def one_line(proc: subprocess.CompletedProcess) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def _write(tmp_path: Path, doc, name="s.json") -> Path:
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def _doc(**changes):
    doc = json.loads(json.dumps(SIDECAR))
    for dotted, value in changes.items():
        *head, last = dotted.split("__")
        d = doc
        for k in head:
            d = d[k]
        d[last] = value
    return doc


@pytest.mark.parametrize("key, value, words", [
    ("camera__fx", HUGE, "key 'camera.fx' is too large a number"),
    ("camera__width", HUGE, "key 'camera.width' is too large a number"),
    ("prior__position_km", [HUGE, 0, 0], "key 'prior.position_km' must be numbers"),
    ("prior__position_sigma_km", -HUGE, "too large a number"),
])
def test_huge_integers_in_a_sidecar(tmp_path, key, value, words):
    with pytest.raises(InputError, match=words):
        load_sidecar(_write(tmp_path, _doc(**{key: value})))


def test_deeply_nested_json_sidecar(tmp_path):
    deep = '{"schema": ' + "[" * 200_000 + "]" * 200_000 + "}"
    with pytest.raises(InputError, match="nested too deeply|not a valid JSON"):
        load_sidecar(_write(tmp_path, deep))
    nested = json.dumps(_doc()).replace('"position_km": [1850.0, 0.0, 0.0]',
                                        '"position_km": ' + "[" * 500 + "]" * 500)
    with pytest.raises(InputError, match="position_km"):
        load_sidecar(_write(tmp_path, nested, "n.json"))


@pytest.mark.parametrize("image_id, words", [
    ("A" * 300, "300 bytes long, over the 128"),
    ("a\x00b", "control character"),
    ("a\nb", "control character"),
    ("a\tb", "control character"),
    ("a\ud800b", "lone surrogate"),
    ("a\\b", "plain name"),
    ("..", "plain name"),
    ("\u00e9" * 70, "140 bytes long"),  # 70 characters, 140 bytes in UTF-8
])
def test_image_ids_that_cannot_name_a_folder(tmp_path, image_id, words):
    path = _write(tmp_path, json.dumps(_doc(image_id=image_id)))  # ensure_ascii: \\ud800
    with pytest.raises(InputError, match=words) as err:
        load_sidecar(path)
    assert "key 'image_id'" in str(err.value) and "\n" not in str(err.value)


def test_a_long_image_id_through_the_command_line_writes_nothing(tmp_path):
    img = tmp_path / "x.png"
    shutil.copy(SAMPLE, img)
    doc = json.loads(SAMPLE.with_suffix(".json").read_text())
    doc["image_id"] = "A" * 300
    img.with_suffix(".json").write_text(json.dumps(doc))
    line = one_line(cli("run", str(img), "--out", str(tmp_path / "out")))
    assert "x.json" in line and "image_id" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("key, value", [("AlphaSamples", "x"), ("AlphaEndingLine", None),
                                        ("BetaLines", 0), ("AlphaStartingSample", "nan")])
def test_a_bad_alpha_cube_is_refused_before_anything_is_written(tmp_path, key, value):
    img = tmp_path / "x.png"
    shutil.copy(SAMPLE, img)
    doc = json.loads(SAMPLE.with_suffix(".json").read_text())
    doc["camera"]["interior_orientation"]["source"]["alpha_cube"][key] = value
    img.with_suffix(".json").write_text(json.dumps(doc))
    line = one_line(cli("run", str(img), "--out", str(tmp_path / "out")))
    assert "x.json" in line and "alpha_cube" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value, words", [
    ("1" + "0" * 400, "too large an integer"),
    ("1" + "0" * 5000, "value not read"),
    ("1e400", "must be int"),
])
def test_huge_numbers_for_an_int_key(value, words):
    with pytest.raises(ConfigError, match=words):
        load_stage_settings([], [f"detect.max_candidates={value}"])


def test_huge_integer_for_a_float_key():
    with pytest.raises(ConfigError, match="too large a number"):
        load_stage_settings([], ["detect.min_confidence=" + "1" * 400])


@pytest.mark.parametrize("address", ["tcp://", "inproc://x", "tcp://host:0", "tcp://:8786",
                                     "ucx", "local:0"])
def test_dask_addresses_refused_as_the_arguments_are_read(tmp_path, address):
    line = one_line(cli("batch", str(SAMPLE), "--out", str(tmp_path / "out"),
                        "--dask", address))
    assert "--dask" in line
    assert not (tmp_path / "out").exists()


def _toy_run(image, out, **kw):
    settings = load_settings([], [], stage_configs=TOY_CONFIGS, default_file=None)
    return runner.run_image(image, settings=settings, out_dir=out, stages=TOY_STAGES, **kw)


def test_a_truncated_manifest_is_a_stage_not_computed(tmp_path):
    image = make_archive(tmp_path / "in", 1)[0]
    out = tmp_path / "out"
    first = _toy_run(image, out)
    manifest = first.stages[1].directory / "manifest.json"
    manifest.write_text(manifest.read_text()[:40])
    rows = image_status(first.image_dir, stages=TOY_STAGES)
    assert [r["key"] is None for r in rows] == [False, True, False]
    again = _toy_run(image, out)
    assert [r.action for r in again.stages] == ["reused", "computed", "reused"]
    assert json.loads(manifest.read_text())["key"] == first.stages[1].key
    assert again.status == "fixed"


def test_a_finished_result_is_reused_from_a_folder_that_cannot_be_written(tmp_path,
                                                                           monkeypatch):
    image = make_archive(tmp_path / "in", 1)[0]
    out = tmp_path / "out"
    first = _toy_run(image, out)
    before = {p: p.stat().st_mtime_ns for p in first.image_dir.rglob("*") if p.is_file()}

    def read_only(*args, **kwargs):  # as a read-only mount answers (root ignores chmod)
        raise OSError(errno.EROFS, "Read-only file system")

    from pipeline.io import atomic

    monkeypatch.setattr(atomic, "atomic_write", read_only)
    monkeypatch.setattr(runner, "atomic_write", read_only)
    monkeypatch.setattr(runner, "write_json_atomic", read_only)
    monkeypatch.setattr(runner.StageStore, "lock", read_only)
    monkeypatch.setattr(runner.StageStore, "set_latest", read_only)
    again = _toy_run(image, out)
    assert [r.action for r in again.stages] == ["reused"] * 3 and again.status == "fixed"
    after = {p: p.stat().st_mtime_ns for p in first.image_dir.rglob("*") if p.is_file()}
    assert after == before
    with pytest.raises(OSError):  # something to write: the error stands
        _toy_run(image, out, force=True)


def test_run_a_b_with_a_bad_goes_on_to_b_and_exits_2_with_a_summary(tmp_path):
    bad = tmp_path / "A.png"
    bad.write_bytes(SAMPLE.read_bytes()[:5000])
    doc = json.loads(SAMPLE.with_suffix(".json").read_text())
    doc["image_id"] = "A"
    bad.with_suffix(".json").write_text(json.dumps(doc))
    proc = cli("run", str(bad), str(SAMPLE), "--out", str(tmp_path / "out"), "--to", "correct",
               "--no-report", "--quiet")
    assert proc.returncode == 2, proc.stderr
    err = [ln for ln in proc.stderr.splitlines() if ln.startswith("selenofix: error")]
    assert len(err) == 1 and "A.png" in err[0] and "truncated PNG" in err[0]
    assert "Traceback" not in proc.stderr
    assert "2 images: 1 bad_input, 1 partial" in proc.stdout
    assert (tmp_path / "out" / "AS15-M-0297" / "01_correct" / "latest").exists()


def test_batch_records_bad_sidecars_as_bad_input_once(tmp_path, toy_workers):
    images = make_archive(tmp_path / "in", 3)
    for img, change in zip(images[1:], [{"camera__fx": HUGE}, {"image_id": "a\nb"}],
                           strict=True):
        img.with_suffix(".json").write_text(json.dumps(_doc(**change)))
    out = tmp_path / "out"
    summary = run_batch(images, out=out, stages_ref=toy_workers, show_progress=False,
                        reports=False)
    assert summary.counts == {"fixed": 1, "bad_input": 2} and summary.exit_status == 2
    rows = {Path(r["input_path"]).name: r for r in read_index(out / "index.sqlite")}
    assert "too large a number" in rows["IMG-001.png"]["reason"]
    assert "control character" in rows["IMG-002.png"]["reason"]
    assert {r["attempts"] for r in rows.values()} == {1}
    again = run_batch(images, out=out, stages_ref=toy_workers, show_progress=False,
                      reports=False)
    assert again.skipped == 3


def test_an_out_that_cannot_be_written_is_one_line(tmp_path, monkeypatch, capsys):
    from pipeline.cli.main import main

    def read_only(self):
        raise OSError(errno.EROFS, "Read-only file system", str(self.root / ".lock"))

    monkeypatch.setattr(runner.StageStore, "lock", read_only)
    code = main(["run", str(SAMPLE), "--out", str(tmp_path / "out"), "--to", "correct"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "01_correct/.lock: cannot write the results (Read-only file system)" in err[0]
