"""The command line as a newcomer meets it: a fast ``--help``, one radius convention, folders
of results for ``status`` and ``report``, a summary after a multi-image ``run``, the suites
listed, ``--out`` alike for ``run`` and ``batch``."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
import time
from contextlib import redirect_stdout
from pathlib import Path

import pytest

from pipeline.cli.main import build_parser
from pipeline.cli.main import main as cli

#: Modules that take tenths of a second each to import: none may load for ``--help``.
HEAVY = ("numpy", "scipy", "yaml", "pyarrow", "rasterio", "matplotlib", "cv2", "spiceypy",
         "tqdm", "pvl", "dask", "skimage", "pycolmap")


def _run(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline.cli.main", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


def test_help_imports_no_heavy_module():
    code = ("import sys; from pipeline.cli.main import build_parser; build_parser(); "
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert proc.stdout.strip() == ""


def test_help_is_fast():
    """Best of 5 wall times of ``selenofix --help`` (the issue's target is 0.3 s on an idle
    machine; 0.6 s leaves room for a loaded one and still fails the 1.1-1.9 s of a CLI that
    imports the library up front)."""
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        proc = _run("--help")
        best = min(best, time.perf_counter() - t0)
        assert proc.returncode == 0 and "catalogue" in proc.stdout
    assert best < 0.6


def _commands(parser, path=()):
    """Every leaf command of the parser, as a tuple of words."""
    import argparse

    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path
        return
    for name, sub in subs[0].choices.items():
        yield from _commands(sub, (*path, name))


def test_every_command_help_prints(capsys):
    """Each sub-command's ``--help`` (whose text may come from the library when shown)."""
    leaves = list(_commands(build_parser()))
    assert ("sidecar",) in leaves and ("catalogue", "select") in leaves
    for words in leaves:
        with pytest.raises(SystemExit) as exc:
            cli([*words, "--help"])
        assert exc.value.code == 0, words
        assert "usage: selenofix " + " ".join(words) in capsys.readouterr().out


def test_simulate_suite_help_lists_the_suites(repo_root):
    import yaml

    proc = _run("simulate", "suite", "--help")
    assert proc.returncode == 0
    names = yaml.safe_load((repo_root / "configs" / "suites.yaml").read_text())["suites"]
    listed = proc.stdout.split("suites (configs/suites.yaml")[1]
    assert len(names) >= 5
    for name in names:
        assert f"\n  {name} " in listed or listed.rstrip().endswith(f"  {name}"), name


def _select(*args) -> list[dict]:
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert cli(["catalogue", "select", *args]) == 0
    return list(csv.DictReader(io.StringIO(buf.getvalue())))


def test_catalogue_select_radius_is_km_unless_unit_says():
    """``--radius 50`` is 50 km (not 50 lunar radii, the whole catalogue); ``--unit R`` and
    ``--unit km`` select the same craters for the same distance."""
    rows = _select("--lat", "-20.5", "--lon", "143.9", "--radius", "50")
    assert 0 < len(rows) < 1000
    assert max(float(r["distance_km"]) for r in rows) <= 50.0
    same = _select("--lat", "-20.5", "--lon", "143.9", "--radius", str(50 / 1737.4),
                   "--unit", "R")
    assert [r["id"] for r in same] == [r["id"] for r in rows]
    wider = _select("--lat", "-20.5", "--lon", "143.9", "--radius", "80")
    assert len(wider) > len(rows)


def test_catalogue_select_empty_says_the_unit(capsys):
    assert cli(["catalogue", "select", "--lat", "0", "--lon", "0", "--radius", "0.001"]) == 0
    captured = capsys.readouterr()
    assert captured.out.strip().count("\n") == 0  # the header only
    assert "--radius is in --unit km" in captured.err


def test_heights_radius_in_km_and_in_r_agree(capsys):
    """The default radius is the seed's 0.05 R; ``--radius 0.05 --unit R`` and the same in
    km give the same estimate."""
    results = []
    for extra in ([], ["--radius", "0.05", "--unit", "R"], ["--radius", str(0.05 * 1737.4)]):
        assert cli(["heights", "--lat", "36", "--lon", "103", "--format", "json", *extra]) == 0
        results.append(json.loads(capsys.readouterr().out))
    assert results[0]["n_ref"] >= 10
    for res in results[1:]:
        assert res["n_ref"] == results[0]["n_ref"]
        assert res["H_N_km"] == pytest.approx(results[0]["H_N_km"], abs=1e-9)


def test_run_and_batch_default_out_alike():
    parser = build_parser()
    run = parser.parse_args(["run", "x.png"])
    batch = parser.parse_args(["batch", "x.png"])
    assert run.out == batch.out == Path("runs")


@pytest.fixture(scope="module")
def two_partial_runs(tmp_path_factory, repo_root):
    """Two sample frames through correct only, in one run: its output and stdout."""
    out = tmp_path_factory.mktemp("runs")
    img = repo_root / "sample_images"
    proc = _run("run", img / "AS15-M-0297.png", img / "AS15-M-0298.png", "--out", out,
                "--to", "correct", "--no-report")
    assert proc.returncode == 0, proc.stderr
    return out, proc.stdout


def test_multi_image_run_ends_with_a_summary(two_partial_runs):
    _, stdout = two_partial_runs
    assert stdout.strip().splitlines()[-1] == "2 images: 2 partial"


def test_status_of_a_folder_of_results(two_partial_runs):
    out, _ = two_partial_runs
    proc = _run("status", out, "--format", "json")
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert [r["image_id"] for r in rows] == ["AS15-M-0297", "AS15-M-0298"]
    for r in rows:
        assert r["status"] == "partial" and r["current"] == 1 and r["missing"] == 4
    proc = _run("status", out)
    assert proc.stdout.strip().splitlines()[-1] == "2 images: 2 partial"


def test_report_of_a_folder_of_results(two_partial_runs):
    out, _ = two_partial_runs
    proc = _run("report", out)
    assert proc.returncode == 0, proc.stderr
    written = [Path(line) for line in proc.stdout.split()]
    assert written == [out / "AS15-M-0297" / "report.html", out / "AS15-M-0298" / "report.html"]
    assert all(p.is_file() for p in written)


def test_status_and_report_refuse_a_folder_without_results(tmp_path):
    for command in ("status", "report"):
        proc = _run(command, tmp_path)
        assert proc.returncode == 2
        assert "nor a folder of them" in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


def test_status_of_a_batch_folder_reads_its_index(two_partial_runs, tmp_path):
    """Every image of the index, one that failed before writing its folder's run.json
    too, with the index's status and reason."""
    import shutil

    from pipeline.run.batch_index import INDEX_NAME, open_index, write_row

    out, _ = two_partial_runs
    batch = tmp_path / "batch"
    shutil.copytree(out, batch, symlinks=True)
    con = open_index(batch / INDEX_NAME)
    try:
        for image_id, status, reason in (("AS15-M-0297", "no_fix", "sigma over the cap"),
                                         ("AS15-M-0298", "partial", None),
                                         ("BROKEN-1", "failed", "cannot read the image")):
            write_row(con, {"input_path": f"/in/{image_id}.png", "image_id": image_id,
                            "status": status, "reason": reason})
    finally:
        con.close()
    proc = _run("status", batch, "--format", "json")
    assert proc.returncode == 0, proc.stderr
    rows = {r["image_id"]: r for r in json.loads(proc.stdout)}
    assert set(rows) == {"AS15-M-0297", "AS15-M-0298", "BROKEN-1"}
    assert rows["AS15-M-0297"]["status"] == "no_fix"
    assert rows["AS15-M-0297"]["problem"] == "sigma over the cap"
    assert rows["AS15-M-0297"]["current"] == 1
    assert rows["BROKEN-1"]["status"] == "failed" and rows["BROKEN-1"]["stages"] == 0
    proc = _run("status", batch)
    assert proc.stdout.strip().splitlines()[-1] == "3 images: 1 failed, 1 no_fix, 1 partial"
