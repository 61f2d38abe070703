"""docs/benchmarks.md against bench/results/*.json, and the seed registry bench/seeds.yaml
(issue 31: documented numbers reproducible from bench/results by one command, and which data
each was measured on)."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "bench" / "results"
TABLE = REPO / "docs" / "benchmarks.md"
SEEDS = REPO / "bench" / "seeds.yaml"
NUMBER = re.compile(r"-?\d+(?:\.\d+)?")


def _value_at(doc, key: str):
    """The test's own reading of a key path: dot-separated names (a name may contain a dot,
    as ``0.5px``: the longest matching name wins) and ``[i]`` list indices."""
    tokens = re.findall(r"\[\d+\]|[^.\[\]]+", key)
    node, i = doc, 0
    while i < len(tokens):
        t = tokens[i]
        if t.startswith("["):
            node, i = node[int(t[1:-1])], i + 1
            continue
        for j in range(len(tokens), i, -1):  # longest dotted name first
            name = ".".join(tokens[i:j])
            if isinstance(node, dict) and name in node:
                node, i = node[name], j
                break
        else:
            raise KeyError(key)
    return node


def _rows():
    rows = []
    for line in TABLE.read_text().splitlines():
        m = re.match(r"\| (.+?) \| (.+?) \| (.+?) \| `(\w+)\.json`: `(.+?)` \| (.*?) \|$", line)
        if m:
            rows.append(m.groups())
    return rows


def test_the_table_has_the_readme_headline_numbers():
    keys = {(r[3], r[4]) for r in _rows()}
    assert len(keys) >= 30
    for needed in (("fix", "tracking_15plus.p95_time_s"), ("fix", "tracking_15plus.fix_rate"),
                   ("detect", "summary.simulated.recall"), ("sample_run", "summary.run_s")):
        assert needed in keys


@pytest.mark.parametrize("row", _rows(), ids=lambda r: f"{r[3]}:{r[4]}")
def test_each_number_equals_its_json(row):
    _, _, cell, name, key, _ = row
    value = _value_at(json.loads((RESULTS / f"{name}.json").read_text()), key)
    values = value if isinstance(value, list) else [value]
    shown = NUMBER.findall(cell.replace(",", ""))
    assert len(shown) == len(values), (cell, value)
    scale = 100.0 if "%" in cell else 1.0
    for text, v in zip(shown, values, strict=True):
        decimals = len(text.split(".")[1]) if "." in text else 0
        assert abs(float(text) - float(v) * scale) <= 0.5 * 10.0**-decimals + 1e-9, (cell, v)


def test_the_table_is_what_the_script_writes_now():
    spec = importlib.util.spec_from_file_location("make_results_table",
                                                  REPO / "scripts" / "make_results_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.render(RESULTS, yaml.safe_load(SEEDS.read_text())) == TABLE.read_text(), \
        "docs/benchmarks.md is stale: run python scripts/make_results_table.py"


def test_every_recorded_seed_is_registered_with_its_status():
    reg = yaml.safe_load(SEEDS.read_text())
    statuses = {"tuning", "seen", "held_out", "timing"}
    for path in sorted(RESULTS.glob("*.json")):
        doc = json.loads(path.read_text())
        if isinstance(doc, dict) and "seed" in doc:
            entry = reg["results"].get(path.name)
            assert entry is not None, f"{path.name} records seed {doc['seed']}: register it"
            assert entry["seed"] == doc["seed"], path.name
    for name, bench in reg["benchmarks"].items():
        assert (REPO / bench["script"]).is_file(), name
        for entry in [bench, *bench.get("suites", {}).values()]:
            assert "status" not in entry or entry["status"] in statuses, (name, entry)
        used = {bench.get("seed"), *bench.get("tuning_seeds", []),
                *(s["seed"] for s in bench.get("suites", {}).values())}
        assert not used & set(bench.get("reserved", [])), f"{name}: a reserved seed was used"


def test_the_readme_quotes_the_resection_time_of_the_results():
    fix = json.loads((RESULTS / "fix.json").read_text())["tracking_15plus"]
    readme = (REPO / "README.md").read_text()
    m = re.search(r"(\d+) ms median, (\d+) ms p95", readme)
    assert m, "the README's identify + resect timing"
    assert int(m.group(1)) == round(fix["median_time_s"] * 1000)
    assert int(m.group(2)) == round(fix["p95_time_s"] * 1000)
