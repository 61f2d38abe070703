"""Layered typed configuration."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import pytest
import yaml

from pipeline.config import (
    CORE_SECTIONS,
    DEFAULT_CONFIG,
    dump_settings,
    load_settings,
    settings_from_dict,
)
from pipeline.errors import ConfigError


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
    from stages import available_stages

    doc = yaml.safe_load(DEFAULT_CONFIG.read_text())
    expected = {**CORE_SECTIONS, **{s.name: s.Config for s in available_stages()}}
    assert set(doc) == set(expected)
    for name, cls in expected.items():
        code = {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(cls()).items()}
        assert (doc[name] or {}) == code, f"configs/default.yaml section {name} differs"
