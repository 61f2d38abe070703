"""The sdist and the wheel: what they carry, and the wheel run from outside the checkout.

Builds the sdist from the checkout, then the wheel from the sdist (as ``python -m build``
does), with this environment's setuptools and no network (``--no-build-isolation``). The
wheel is unpacked into a folder put first on ``sys.path`` of a child process, so its
``pipeline`` and ``stages`` are the ones imported (this environment's editable install comes
after), with this environment's dependencies. ``.ci/run`` installs it into a fresh venv.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tarfile
import textwrap
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "sample_images" / "AS15-M-0297.png"
pytestmark = pytest.mark.slow


def _tracked(*folders: str) -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z", *folders], cwd=REPO, capture_output=True,
                         check=True).stdout.decode()
    return sorted(p for p in out.split("\0") if p)


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-c", "import sys; from setuptools import build_meta; "
                    "build_meta.build_sdist(sys.argv[1])", str(out)], cwd=REPO, check=True,
                   capture_output=True)
    (sdist,) = out.glob("selenofix-*.tar.gz")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "--quiet", "--wheel-dir", str(out), str(sdist)], cwd=out, check=True,
                   capture_output=True)
    (wheel,) = out.glob("selenofix-*.whl")
    return {"sdist": sdist, "wheel": wheel}


def test_the_wheel_installs_only_pipeline_and_stages_at_top_level(dist):
    names = zipfile.ZipFile(dist["wheel"]).namelist()
    top = {n.split("/")[0] for n in names}
    info = {t for t in top if t.endswith(".dist-info")}
    assert len(info) == 1 and top - info == {"pipeline", "stages"}, sorted(top)
    assert not any(n.startswith(("pipeline/tests", "pipeline/configs", "pipeline/data"))
                   for n in names)


def test_the_wheel_carries_the_configuration_and_the_data_byte_for_byte(dist):
    z = zipfile.ZipFile(dist["wheel"])
    names = set(z.namelist())
    files = _tracked("configs", "data")
    assert "configs/default.yaml" in files and "data/dem/LDEM_4.IMG" in files
    missing = [f for f in files if f"pipeline/_resources/{f}" not in names]
    assert not missing, f"not in the wheel: {missing}"
    for f in files:
        packed = hashlib.sha256(z.read(f"pipeline/_resources/{f}")).hexdigest()
        assert packed == hashlib.sha256((REPO / f).read_bytes()).hexdigest(), f


def test_the_sdist_carries_what_the_wheel_is_built_from(dist):
    with tarfile.open(dist["sdist"]) as t:
        names = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    wanted = _tracked("configs", "data") + ["setup.py", "pyproject.toml", "MANIFEST.in",
                                             "constraints.txt", "README.md", "LICENSE",
                                             "pipeline/core/config.py", "stages/resect.py"]
    assert not [f for f in wanted if f not in names]
    assert not any(n.startswith(("tests/", "bench/", "sample_images/")) for n in names)


def test_the_wheel_runs_the_sample_outside_the_checkout(dist, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(dist["wheel"]).extractall(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code = textwrap.dedent(f"""
        import json, sys
        sys.path.insert(0, {str(site)!r})
        import pipeline
        from pipeline.core.config import DEFAULT_CONFIG, resource_root
        print(json.dumps({{"package": pipeline.__file__, "root": str(resource_root()),
                           "config": str(DEFAULT_CONFIG)}}))
        from pipeline.cli.main import entry
        sys.argv = ["selenofix", *sys.argv[1:]]
        entry()
    """)

    def selenofix(*args):
        return subprocess.run([sys.executable, "-c", code, *args], cwd=elsewhere,
                              capture_output=True, text=True, timeout=300)

    helped = selenofix("--help")
    assert helped.returncode == 0, helped.stderr
    where = json.loads(helped.stdout.splitlines()[0])
    assert where["package"] == str(site / "pipeline" / "__init__.py")
    assert where["root"] == str(site / "pipeline" / "_resources")
    assert Path(where["config"]).is_file()
    assert "run" in helped.stdout
    done = selenofix("run", str(SAMPLE), "--out", "runs")
    assert done.returncode == 0, done.stderr[-2000:]
    fix = json.loads((elsewhere / "runs" / "AS15-M-0297" / "fix.json").read_text())
    assert fix["status"] == "fixed", fix
    image = elsewhere / "runs" / "AS15-M-0297"
    bundled = site / "pipeline" / "_resources"
    run = json.loads((image / "run.json").read_text())
    assert run["config_sources"] == [str(bundled / "configs" / "default.yaml")]
    inputs = json.loads((image / "05_heights" / "latest" / "manifest.json").read_text())
    text = json.dumps(inputs)
    assert str(bundled / "data" / "dem" / "LDEM_4.LBL") in text
    assert str(bundled / "data" / "catalogue" / "unified.parquet") in text
    assert str(REPO / "data") not in text and str(REPO / "configs") not in json.dumps(run)
