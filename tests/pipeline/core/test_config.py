"""Layered typed configuration."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import pytest
import yaml

from pipeline.core.config import (
    CORE_SECTIONS,
    DEFAULT_CONFIG,
    dump_settings,
    in_interval,
    load_settings,
    parse_interval,
    settings_from_dict,
)
from pipeline.core.errors import ConfigError


@dataclass(frozen=True)
class DemoConfig:
    min_diameter_px: float = 6.0
    scales: int = 6
    backend: Literal["opencv", "kornia"] = "opencv"
    enabled: bool = True
    bins: tuple[float, ...] = (10.0, 20.0)


STAGES = {"detect": DemoConfig}


def load(files=(), overrides=()):
    return load_settings(files, overrides, stage_configs=STAGES, default_file=None)


def test_defaults_and_layers(tmp_path):
    s = load()
    assert s.section("detect") == DemoConfig()
    f = tmp_path / "user.yaml"
    f.write_text("detect:\n  scales: 4\n  min_diameter_px: 8\n")
    s = load([f], ["detect.scales=5", "detect.backend=kornia", "detect.bins=[1, 2.5]"])
    d = s.section("detect")
    assert d.scales == 5 and d.min_diameter_px == 8.0 and isinstance(d.min_diameter_px, float)
    assert d.backend == "kornia" and d.bins == (1.0, 2.5)
    assert s.sources == (str(f), "--set detect.scales=5", "--set detect.backend=kornia",
                         "--set detect.bins=[1, 2.5]")


@pytest.mark.parametrize("text, match", [
    ("detect:\n  scale: 4\n", r"user.yaml: unknown key 'detect.scale'"),
    ("detect:\n  scales: 4.5\n", r"user.yaml: key 'detect.scales' must be int"),
    ("detect:\n  enabled: 1\n", r"key 'detect.enabled' must be bool"),
    ("detect:\n  backend: cuda\n", r"key 'detect.backend' must be 'opencv' \| 'kornia'"),
    ("detect:\n  min_diameter_px: .nan\n", r"'detect.min_diameter_px' is NaN"),
    ("detekt:\n  scales: 4\n", r"unknown section 'detekt'"),
    ("detect: 5\n", r"section 'detect' must be a mapping"),
    ("detect: [\n", r"not valid YAML"),
])
def test_bad_config_file_names_key_and_file(tmp_path, text, match):
    f = tmp_path / "user.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load([f])


def test_bad_override_names_set():
    with pytest.raises(ConfigError, match=r"--set detect.scales: key 'detect.scales' must be int"):
        load(overrides=["detect.scales=many"])
    with pytest.raises(ConfigError, match="expected section.key=value"):
        load(overrides=["detect=3"])


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load([tmp_path / "nope.yaml"])


def test_yaml_is_loaded_safely(tmp_path):
    f = tmp_path / "evil.yaml"
    f.write_text("detect:\n  scales: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load([f])


def test_saved_config_round_trips():
    s = load(overrides=["detect.scales=3"])
    again = settings_from_dict(yaml.safe_load(dump_settings(s)), source="saved",
                               stage_configs=STAGES)
    assert again.sections == s.sections


def test_default_yaml_matches_code_defaults():
    from pipeline.run.registry import available_stages

    doc = yaml.safe_load(DEFAULT_CONFIG.read_text())
    expected = {**CORE_SECTIONS, **{s.name: s.Config for s in available_stages()}}
    assert set(doc) == set(expected)
    for name, cls in expected.items():
        code = {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(cls()).items()}
        assert (doc[name] or {}) == code, f"configs/default.yaml section {name} differs"


@dataclass(frozen=True)
class RangedConfig:
    min_diameter_px: float = 6.0
    threshold: float = 10.0
    cap: float | None = None
    ratios: tuple[float, ...] = (0.2,)
    scales: int = 4

    RANGES = {"min_diameter_px": "(0, inf)", "threshold": "[0, inf]", "cap": "(0, 10]",
              "ratios": "(0, 1]", "scales": "[1, inf)"}
    ORDERED = (("min_diameter_px", "threshold"),)


def test_numbers_outside_their_range_name_the_key_and_source(tmp_path):
    """A number outside its section's RANGES interval is refused when loaded, naming the key
    and the --set or file it came from; the interval's ends, inf where the interval holds it
    and None of an optional key pass; each item of a tuple is checked."""
    stages = {"detect": RangedConfig}

    def ranged(files=(), overrides=()):
        return load_settings(files, overrides, stage_configs=stages, default_file=None)

    ok = ranged(overrides=["detect.threshold=.inf", "detect.cap=10", "detect.scales=1"])
    assert ok.section("detect").threshold == float("inf") and ok.section("detect").cap == 10
    for typed in ("inf", "INF", "+inf"):  # what people type for YAML's .inf
        assert ranged(overrides=[f"detect.threshold={typed}"]).section("detect").threshold \
            == float("inf")
    with pytest.raises(ConfigError, match="must be float, got 'infinite'"):
        ranged(overrides=["detect.threshold=infinite"])
    # PyYAML reads 1e1 and 2E-1 as text (YAML 1.1 wants 1.0e+1): a float key takes them
    got = ranged(overrides=["detect.threshold=1e1", "detect.ratios=[2E-1, .5e0]"])
    assert got.section("detect").threshold == 10.0
    assert got.section("detect").ratios == (0.2, 0.5)
    cfg = tmp_path / "exp.yaml"
    cfg.write_text("detect:\n  min_diameter_px: 5e0\n")
    assert ranged(files=[cfg]).section("detect").min_diameter_px == 5.0
    with pytest.raises(ConfigError, match="must be int, got '1e1'"):
        ranged(overrides=["detect.scales=1e1"])
    with pytest.raises(ConfigError, match="must be float, got '1e'"):
        ranged(overrides=["detect.threshold=1e"])
    assert ranged().section("detect").cap is None
    for override, interval in (("detect.min_diameter_px=-5", "(0, inf)"),
                               ("detect.min_diameter_px=0", "(0, inf)"),
                               ("detect.cap=10.5", "(0, 10]"),
                               ("detect.ratios=[0.2, 1.5]", "(0, 1]"),
                               ("detect.scales=0", "[1, inf)")):
        with pytest.raises(ConfigError, match=rf"--set {override.split('=')[0]}.*must be in "
                                              rf"\{interval[0]}{interval[1:-1]}\{interval[-1]}"):
            ranged(overrides=[override])
    f = tmp_path / "c.yaml"
    f.write_text("detect:\n  threshold: -1\n")
    with pytest.raises(ConfigError, match=r"c\.yaml.*'detect\.threshold' must be in \[0, inf\]"):
        ranged([f])
    # a pair of ORDERED keys out of order names the --set that broke it
    with pytest.raises(ConfigError, match=r"--set detect.threshold.*'detect.min_diameter_px' "
                                          r"\(6.0\) must not exceed 'detect.threshold'"):
        ranged(overrides=["detect.threshold=2"])
    assert ranged(overrides=["detect.threshold=6"]).section("detect").threshold == 6.0
    with pytest.raises(ValueError):
        parse_interval("0, 1")
    assert in_interval(1.0, "[0, 1]") and not in_interval(1.0, "[0, 1)")


def test_every_number_of_every_section_has_a_range():
    """Each int/float key of the stages' and core sections has a RANGES interval (so a new key
    cannot skip it), each interval parses, and the defaults lie inside."""
    import typing

    from pipeline.run.registry import available_stages

    sections = {**CORE_SECTIONS, **{s.name: s.Config for s in available_stages()}}
    for name, cls in sections.items():
        ranges = getattr(cls, "RANGES", {})
        hints = typing.get_type_hints(cls)
        fields = {f.name: hints[f.name] for f in dataclasses.fields(cls)}
        assert set(ranges) <= set(fields), f"{name}: RANGES names unknown keys"
        for key, tp in fields.items():
            text = str(tp)
            numeric = tp in (int, float) or "float" in text or "int" in text
            if numeric and tp is not bool:
                assert key in ranges, f"{name}.{key} has no RANGES interval"
        for key, interval in ranges.items():
            parse_interval(interval)
            value = getattr(cls(), key)
            for v in (value if isinstance(value, tuple) else (value,)):
                if isinstance(v, int | float) and not isinstance(v, bool):
                    assert in_interval(float(v), interval), f"{name}.{key} default {v}"
    from pipeline.run import registry

    registry.load_settings([], [])  # configs/default.yaml itself passes
