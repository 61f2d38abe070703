"""Property tests (hypothesis) of the configuration and sidecar parsers: whatever they are
given, they return a valid result or raise the project's one-line error (ConfigError,
InputError), never another exception (a traceback for the user)."""

from __future__ import annotations

import copy
import json
import tempfile
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.core.config import dump_settings, parse_override, read_config_file
from pipeline.core.errors import ConfigError, InputError
from pipeline.io.sidecar import Sidecar, load_sidecar, validate_sidecar
from pipeline.run.registry import load_settings
from tests.pipeline.toy_data import SIDECAR

FAST = settings(max_examples=80, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])

#: every (section, key) of this installation's configuration, from its own dump
KEYS = sorted((s, k) for s, body in yaml.safe_load(dump_settings(load_settings())).items()
              if isinstance(body, dict) for k in body)

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=8)

value_text = st.one_of(
    st.text(max_size=30),
    json_values.map(lambda v: json.dumps(v)),
    st.sampled_from(["-1", "0", "1e400", "nan", "-inf", "[1, 2]", "{a: 1}", "yes", "'x'",
                     "!!python/object:os.system", "&a [*a]", "0x10", "1_000", "~", "inf"]))


@FAST
@given(st.one_of(st.sampled_from(KEYS).map(lambda sk: f"{sk[0]}.{sk[1]}"),
                 st.text(max_size=20)), value_text)
def test_an_override_gives_settings_or_a_config_error(lhs, rhs):
    text = f"{lhs}={rhs}"
    try:
        section, key, _ = parse_override(text)
    except ConfigError:
        return
    assert f"{section}.{key}" == lhs.strip()
    try:
        s = load_settings(overrides=[text])
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    assert s.sources[-1] == f"--set {text}"


@FAST
@given(st.one_of(st.text(max_size=200),
                 st.dictionaries(st.sampled_from([s for s, _ in KEYS] + ["nosuch"]),
                                 st.dictionaries(st.sampled_from([k for _, k in KEYS]),
                                                 json_values, max_size=3) | json_values,
                                 max_size=3).map(lambda d: yaml.safe_dump(d))))
def test_a_config_file_gives_settings_or_a_config_error(text):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.yaml"
        path.write_text(text, encoding="utf-8")
        try:
            doc = read_config_file(path)
        except ConfigError as exc:
            assert str(path) in str(exc)
            return
        assert isinstance(doc, dict)
        try:
            load_settings([path])
        except ConfigError:
            pass


#: every path into the valid sidecar, to replace or delete
def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


SIDECAR_PATHS = [p for p in _paths(SIDECAR) if p]


def _edit(doc, path, value, delete):
    doc = copy.deepcopy(doc)
    node = doc
    for k in path[:-1]:
        node = node[k]
    if delete and isinstance(node, dict):
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


@FAST
@given(st.lists(st.tuples(st.sampled_from(SIDECAR_PATHS), json_values, st.booleans()),
                min_size=1, max_size=3))
def test_a_sidecar_gives_a_sidecar_or_an_input_error(edits):
    doc = SIDECAR
    for path, value, delete in edits:
        try:
            doc = _edit(doc, path, value, delete)
        except (KeyError, IndexError, TypeError):  # an earlier edit removed the parent
            continue
    try:
        s = validate_sidecar(doc, "x.json")
    except InputError as exc:
        assert "x.json" in str(exc) and "\n" not in str(exc)
        return
    assert isinstance(s, Sidecar) and s.image_id == doc["image_id"]


@FAST
@given(st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_a_sidecar_file_of_any_bytes_gives_an_input_error_or_a_sidecar(raw):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.json"
        path.write_bytes(raw)
        try:
            load_sidecar(path)
        except InputError as exc:
            assert str(path) in str(exc)
