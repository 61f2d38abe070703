"""The runner and the store: keys, reuse, --from/--to/--force, kills and concurrent runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.core.config import load_settings
from pipeline.core.errors import InputError
from pipeline.run.runner import run_image
from pipeline.run.store import read_manifest
from tests.pipeline.toy_stages import TOY_CONFIGS, TOY_STAGES

HERE = Path(__file__).resolve().parents[1]


def settings(*overrides: str):
    return load_settings([], list(overrides), stage_configs=TOY_CONFIGS, default_file=None)


def run(image, out, *overrides, **kw):
    return run_image(image, settings=settings(*overrides), out_dir=out, stages=TOY_STAGES, **kw)


def version_dirs(out: Path) -> dict[str, list[str]]:
    image_dir = out / "TOY-0001"
    return {d.name: sorted(v.name for v in d.iterdir() if v.name.startswith("v"))
            for d in sorted(image_dir.iterdir()) if d.is_dir()}


def test_first_run_computes_second_reuses(toy_image, tmp_path):
    out = tmp_path / "runs"
    first = run(toy_image, out)
    assert first.status == "fixed"
    assert [r.action for r in first.stages] == ["computed"] * 3
    second = run(toy_image, out)
    assert [r.action for r in second.stages] == ["reused"] * 3
    assert [r.key for r in second.stages] == [r.key for r in first.stages]
    image_dir = out / "TOY-0001"
    assert (image_dir / "01_correct" / "latest").resolve() == first.stages[0].directory
    assert (image_dir / "03_resect" / "latest").resolve().name.startswith("v2-")
    fix = json.loads((image_dir / "fix.json").read_text())
    assert fix["status"] == "fixed"
    assert fix["stages"]["detect"] == f"v1-{first.stages[1].key}"
    m = read_manifest(first.stages[1].directory)
    assert m["stage"] == "detect" and m["key"] == first.stages[1].key
    assert m["upstream"] == {"correct": first.stages[0].key}
    assert set(m["inputs"]) == {"image", "meta"} and len(m["inputs"]["image"]["sha256"]) == 64
    assert m["config"] == {"threshold": 0.5, "sleep_s": 0.0, "fail": False, "die_once_marker": ""}
    assert "count.json" in m["files"] and m["elapsed_s"] >= 0


def test_changed_setting_recomputes_that_stage_and_downstream_only(toy_image, tmp_path):
    out = tmp_path / "runs"
    first = run(toy_image, out)
    second = run(toy_image, out, "detect.threshold=0.9")
    assert [r.action for r in second.stages] == ["reused", "computed", "computed"]
    assert second.stages[0].key == first.stages[0].key
    assert second.stages[1].key != first.stages[1].key
    assert second.stages[2].key != first.stages[2].key
    # both versions are kept; latest points to the new one
    dirs = version_dirs(out)
    assert len(dirs["02_detect"]) == 2 and len(dirs["01_correct"]) == 1


def test_changed_input_file_changes_every_key(toy_image, tmp_path):
    out = tmp_path / "runs"
    first = run(toy_image, out)
    meta = toy_image.with_suffix(".json")
    doc = json.loads(meta.read_text())
    doc["time_utc"] = "1971-07-31T01:25:27.443Z"
    meta.write_text(json.dumps(doc))
    second = run(toy_image, out)
    assert all(a.key != b.key for a, b in zip(first.stages, second.stages, strict=True))


def test_to_is_inclusive_and_from_requires_earlier_stages(toy_image, tmp_path):
    out = tmp_path / "runs"
    partial = run(toy_image, out, to_stage="detect")
    assert [r.name for r in partial.stages] == ["correct", "detect"]
    assert partial.status == "partial"
    assert not (out / "TOY-0001" / "fix.json").exists()
    resumed = run(toy_image, out, from_stage="resect")
    assert [r.action for r in resumed.stages] == ["reused", "reused", "computed"]
    with pytest.raises(InputError, match="stage 'detect' has no current result"):
        run(toy_image, out, "detect.threshold=0.1", from_stage="resect")


def test_force_recomputes_selected_stages(toy_image, tmp_path):
    out = tmp_path / "runs"
    run(toy_image, out)
    again = run(toy_image, out, from_stage="detect", to_stage="detect", force=True)
    assert [r.action for r in again.stages] == ["reused", "computed"]
    assert len(version_dirs(out)["02_detect"]) == 1


def test_no_fix_outcome_stops_and_is_remembered(toy_image, tmp_path):
    out = tmp_path / "runs"
    result = run(toy_image, out, "detect.threshold=2.0")
    assert result.status == "no_fix" and "nothing above threshold" in result.reason
    assert [r.name for r in result.stages] == ["correct", "detect"]
    fix = json.loads((out / "TOY-0001" / "fix.json").read_text())
    assert fix["status"] == "no_fix" and "position_km" not in fix
    again = run(toy_image, out, "detect.threshold=2.0")
    assert again.status == "no_fix" and again.stages[1].action == "reused"


def test_camera_of_the_fix_is_copied_and_removed_with_it(toy_image, tmp_path):
    out = tmp_path / "runs"
    assert run(toy_image, out).status == "fixed"
    image_dir = out / "TOY-0001"
    stage_tsai = image_dir / "03_resect" / "latest" / "camera.tsai"
    assert (image_dir / "camera.tsai").read_text() == stage_tsai.read_text()
    assert run(toy_image, out, "detect.threshold=2.0").status == "no_fix"
    assert not (image_dir / "camera.tsai").exists()  # no camera of an earlier fix left behind
    assert run(toy_image, out).status == "fixed"  # reused: copied again
    assert (image_dir / "camera.tsai").read_text() == stage_tsai.read_text()


def test_failing_stage_leaves_no_stage_directory(toy_image, tmp_path):
    out = tmp_path / "runs"
    with pytest.raises(RuntimeError, match="toy failure"):
        run(toy_image, out, "detect.fail=true")
    detect_dir = out / "TOY-0001" / "02_detect"
    assert [p.name for p in detect_dir.iterdir()] == [".lock"]


def test_bad_image_writes_nothing(toy_image, tmp_path):
    out = tmp_path / "runs"
    bad = toy_image.with_name("BAD.png")
    bad.write_bytes(toy_image.read_bytes()[:200])
    bad.with_suffix(".json").write_text(toy_image.with_suffix(".json").read_text())
    with pytest.raises(InputError, match="truncated PNG"):
        run(bad, out)
    assert not out.exists()


def test_image_of_another_size_than_its_camera_writes_nothing(toy_image, tmp_path):
    """The size check is made before the output folder exists (it was the correct stage's,
    which left config.yaml and a lock behind)."""
    out = tmp_path / "runs"
    doc = json.loads(toy_image.with_suffix(".json").read_text())
    doc["camera"]["width"] += 1
    other = toy_image.with_name("WIDE.png")
    other.write_bytes(toy_image.read_bytes())
    other.with_suffix(".json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="the sidecar's camera") as info:
        run(other, out)
    assert "WIDE.png" in str(info.value)
    assert not out.exists()


def _toy_process(image, out, *overrides):
    return subprocess.Popen([sys.executable, str(HERE / "run_toy.py"), str(image), str(out),
                             *overrides], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def test_kill_during_stage_then_rerun_gives_same_result(toy_image, tmp_path):
    reference = run(toy_image, tmp_path / "ref", "detect.sleep_s=0.0")
    out = tmp_path / "runs"
    proc = _toy_process(toy_image, out, "detect.sleep_s=30")
    detect_dir = out / "TOY-0001" / "02_detect"
    deadline = time.time() + 30
    while time.time() < deadline and not list(detect_dir.glob(".tmp-*/partial.txt")):
        time.sleep(0.05)
    assert list(detect_dir.glob(".tmp-*/partial.txt")), "detect never started"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)
    assert not [d for d in detect_dir.iterdir() if d.name.startswith("v")]
    rerun = run(toy_image, out, "detect.sleep_s=30", to_stage="correct")
    assert rerun.stages[0].action == "reused"
    final = run(toy_image, out, "detect.sleep_s=0.0")
    assert [r.action for r in final.stages] == ["reused", "computed", "computed"]
    assert not list(detect_dir.glob(".tmp-*"))
    got = json.loads((out / "TOY-0001" / "fix.json").read_text())
    want = json.loads((tmp_path / "ref" / "TOY-0001" / "fix.json").read_text())
    assert got == want
    assert [r.key for r in final.stages] == [r.key for r in reference.stages]


def test_two_concurrent_runs_give_one_result(toy_image, tmp_path):
    out = tmp_path / "runs"
    procs = [_toy_process(toy_image, out, "detect.sleep_s=1.0") for _ in range(2)]
    results = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=60)
        assert p.returncode == 0, stderr
        results.append(json.loads(stdout))
    assert results[0]["keys"] == results[1]["keys"]
    actions = sorted(r["actions"]["detect"] for r in results)
    assert actions == ["computed", "reused"]
    assert all(len(v) == 1 for v in version_dirs(out).values())


def test_status_tells_current_from_stale(toy_image, tmp_path):
    from pipeline.run.status import image_status

    out = tmp_path / "runs"
    result = run(toy_image, out, "detect.threshold=0.7")
    rows = image_status(out / "TOY-0001", stages=TOY_STAGES)
    assert [r["stage"] for r in rows] == ["correct", "detect", "resect"]
    assert all(r["current"] for r in rows)
    assert [r["key"] for r in rows] == [r.key for r in result.stages]
    assert all(r["elapsed_s"] >= 0 and r["outcome"] == "ok" for r in rows)
    toy_image.write_bytes(toy_image.read_bytes())  # same bytes: still current
    assert all(r["current"] for r in image_status(out / "TOY-0001", stages=TOY_STAGES))
    meta = toy_image.with_suffix(".json")
    meta.write_text(meta.read_text().replace("01:25:02.243Z", "01:25:27.443Z"))
    assert not any(r["current"] for r in image_status(out / "TOY-0001", stages=TOY_STAGES))


def test_an_edited_or_removed_output_is_recomputed_and_shown(toy_image, tmp_path, caplog):
    from pipeline.run.status import image_status

    out = tmp_path / "runs"
    first = run(toy_image, out)
    detect_dir = first.stages[1].directory
    m = read_manifest(detect_dir)
    assert set(m["file_sha256"]) == set(m["files"]) == {"count.json", "partial.txt"}
    good = (detect_dir / "count.json").read_text()
    (detect_dir / "count.json").write_text('{"count": 999}')
    rows = image_status(out / "TOY-0001", stages=TOY_STAGES)
    assert [r["modified"] for r in rows] == [[], ["count.json"], []]
    with caplog.at_level("WARNING", logger="selenofix"):
        second = run(toy_image, out)
    assert [r.action for r in second.stages] == ["reused", "computed", "reused"]
    assert [r.key for r in second.stages] == [r.key for r in first.stages]
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1 and "count.json" in warnings[0] and "recomputing" in warnings[0]
    assert (detect_dir / "count.json").read_text() == good
    assert all(not r["modified"] for r in image_status(out / "TOY-0001", stages=TOY_STAGES))
    (first.stages[0].directory / "scaled.npy").unlink()
    with pytest.raises(InputError, match="--from detect: stage 'correct' has files changed "
                                         r"since it wrote them \(scaled.npy\)"):
        run(toy_image, out, from_stage="detect")
    third = run(toy_image, out)
    assert [r.action for r in third.stages] == ["computed", "reused", "reused"]
    assert [r.action for r in run(toy_image, out).stages] == ["reused"] * 3


def test_a_manifest_without_digests_is_reused_as_before(toy_image, tmp_path):
    from pipeline.run.store import write_manifest

    out = tmp_path / "runs"
    first = run(toy_image, out)
    for report in first.stages:
        m = read_manifest(report.directory)
        del m["file_sha256"]
        write_manifest(report.directory / "manifest.json", m)
    assert [r.action for r in run(toy_image, out).stages] == ["reused"] * 3


def test_preflight_runs_for_the_stages_to_compute_only(toy_image, tmp_path, monkeypatch):
    from pipeline.core.errors import ConfigError

    detect = TOY_STAGES[1]
    out = tmp_path / "runs"
    run(toy_image, out)

    def refuse(config, sidecar):
        raise ConfigError(None, "this machine cannot")

    monkeypatch.setattr(detect, "preflight", staticmethod(refuse))
    assert [r.action for r in run(toy_image, out).stages] == ["reused"] * 3  # nothing to do
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    with pytest.raises(ConfigError, match="this machine cannot"):
        run(toy_image, out, force=True)
    with pytest.raises(ConfigError):
        run(toy_image, tmp_path / "fresh")
    assert not (tmp_path / "fresh").exists()
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before


def test_an_infinite_setting_is_written_as_inf_and_reused(toy_image, tmp_path):
    """JSON has no infinity: keys, manifests and config.yaml carry "inf", read back as the
    number (before, any .inf setting stopped the run with a ValueError traceback)."""
    from pipeline.run.status import image_status

    out = tmp_path / "runs"
    first = run(toy_image, out, "detect.sleep_s=0", "detect.threshold=.inf")
    assert first.status in ("fixed", "no_fix")
    m = read_manifest(first.stages[1].directory)
    assert m["config"]["threshold"] == "inf"
    assert "threshold: inf" in (out / "TOY-0001" / "config.yaml").read_text()
    again = run(toy_image, out, "detect.threshold=inf")  # typed as people type it
    assert [r.action for r in again.stages][:2] == ["reused", "reused"]
    assert all(r["current"] for r in image_status(out / "TOY-0001", stages=TOY_STAGES)
               if r["key"] is not None)
