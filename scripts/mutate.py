"""Mutation testing of the core (``make mutate``; docs/testing.md): each module against its own
tests only, with mutmut, one module at a time, in a copy of the checkout under
``build/mutate/<module>/`` (the working tree is never mutated).

For each module it writes ``build/mutate/<module>/summary.json`` (counts, score, every
surviving mutant with its diff) and prints one line; ``--only NAME`` runs some of them.
The score is killed / (killed + survived); a mutant whose function no selected test calls
counts as survived.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "build" / "mutate"

#: module -> (file to mutate, its own tests)
MODULES: dict[str, tuple[str, list[str]]] = {
    "selenography": ("pipeline/geometry/selenography.py",
                     ["tests/pipeline/geometry/test_selenography.py",
                      "tests/pipeline/geometry/test_selenography_edges.py",
                      "tests/pipeline/geometry/test_properties.py"]),
    "camera": ("pipeline/geometry/camera.py",
               ["tests/pipeline/geometry/test_camera.py",
                "tests/pipeline/geometry/test_principal_point.py",
                "tests/pipeline/geometry/test_properties.py"]),
    "resection": ("pipeline/resect/resection.py",
                  ["tests/pipeline/resect/test_resection.py",
                   "tests/pipeline/resect/test_integrity.py",
                   "tests/pipeline/resect/test_opencv_baseline.py",
                   "tests/pipeline/geometry/test_principal_point.py"]),
    "transform": ("pipeline/science/transform.py",
                  ["tests/pipeline/science/test_transform.py",
                   "tests/pipeline/science/test_weighted_fits.py"]),
    "idw": ("pipeline/science/idw.py", ["tests/pipeline/science/test_idw.py",
                                        "tests/pipeline/science/test_idw_edges.py"]),
    "heights_comparison": ("pipeline/science/heights_comparison.py",
                           ["tests/pipeline/science/test_heights_comparison.py",
                            "tests/pipeline/science/test_heights_bruteforce.py"]),
    "catalogue": ("pipeline/catalogue/catalogue.py",
                  ["tests/pipeline/catalogue/test_catalogue.py",
                   "tests/pipeline/catalogue/test_selection_edges.py"]),
}

#: copied into each work folder; the large read-only data are linked
COPY = ("pipeline", "stages", "tests", "pyproject.toml", "setup.py")
LINK = ("data", "configs", "sample_images")


def _setup(name: str, source: str, tests: list[str]) -> Path:
    work = OUT / name
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for item in COPY:
        src = REPO / item
        if src.is_dir():
            shutil.copytree(src, work / item, ignore=ignore)
        elif src.exists():
            shutil.copy2(src, work / item)
    for item in LINK:
        (work / item).symlink_to(REPO / item)
    tests = [t for t in tests if (REPO / t).exists()]
    lines = ["[mutmut]", "source_paths = pipeline/", f"only_mutate = {source}",
             "pytest_add_cli_args_test_selection ="] + [f"    {t}" for t in tests] + [
             "pytest_add_cli_args = -p no:cacheprovider", "also_copy =",
             "    stages/", "    data", "    configs", "    sample_images",
             "use_git_change_detection = false", ""]
    (work / "setup.cfg").write_text("\n".join(lines))
    return work


def _mutmut(work: Path, *args: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("mutmut")
    return subprocess.run([str(exe), *args], cwd=work, capture_output=True, text=True)


#: run in the work folder: the diff of each named mutant, in one process (``mutmut show``
#: per mutant would start mutmut once each)
_DIFFS = """
import json, sys
from mutmut.__main__ import find_mutant, get_diff_for_mutant
out = {}
for name in json.load(sys.stdin):
    out[name] = get_diff_for_mutant(name, path=find_mutant(name).path)
print(json.dumps(out))
"""


def _diffs(work: Path, names: list[str]) -> dict[str, str]:
    if not names:
        return {}
    done = subprocess.run([sys.executable, "-c", _DIFFS], cwd=work, input=json.dumps(names),
                          capture_output=True, text=True)
    return json.loads(done.stdout) if done.returncode == 0 else {}


def run_module(name: str) -> dict:
    source, tests = MODULES[name]
    work = _setup(name, source, tests)
    t0 = time.perf_counter()
    _mutmut(work, "run", "--max-children", "1")
    results = _mutmut(work, "results", "--all", "true").stdout
    status: dict[str, str] = {}
    for line in results.splitlines():
        if ":" in line:
            key, _, value = line.strip().rpartition(": ")
            status[key] = value.strip()
    counts: dict[str, int] = {}
    for s in status.values():
        counts[s] = counts.get(s, 0) + 1
    names = [k for k, s in status.items() if s in ("survived", "no tests")]
    diffs = _diffs(work, names)
    survivors = [{"mutant": k, "status": status[k],
                  "diff": [x for x in diffs.get(k, "").splitlines()
                           if x[:1] in "+-" and x[:3] not in ("---", "+++")]} for k in names]
    killed = counts.get("killed", 0) + counts.get("timeout", 0)
    judged = killed + counts.get("survived", 0) + counts.get("no tests", 0)
    summary = {"module": name, "source": source, "tests": tests, "counts": counts,
               "killed": killed, "judged": judged,
               "score": killed / judged if judged else float("nan"),
               "seconds": round(time.perf_counter() - t0, 1), "survivors": survivors}
    (work / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", choices=sorted(MODULES), help="modules to run")
    args = ap.parse_args(argv)
    for name in args.only or MODULES:
        s = run_module(name)
        print(f"{name:20s} {s['killed']:5d} / {s['judged']:5d} killed  score {s['score']:.3f}  "
              f"({s['seconds']:.0f} s; {s['counts']})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
