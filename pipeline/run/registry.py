"""The stage registry: the one place of the library that imports ``stages``.

``STAGE_ORDER`` is the order of CONVENTIONS; :func:`available_stages` returns the stage classes
of this installation in that order (a stage whose module is not part of this version is
simply not in the list, and the pipeline ends before it). :func:`load_settings` and
:func:`settings_from_dict` are those of :mod:`pipeline.core.config` with the sections of these
stages.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.core import config as _config
from pipeline.run.stage import Stage

STAGE_ORDER = ("correct", "detect", "identify", "resect", "heights")


def _stage_class(module_name: str) -> type[Stage]:
    module = importlib.import_module(f"stages.{module_name}")
    found = [obj for obj in vars(module).values()
             if inspect.isclass(obj) and issubclass(obj, Stage) and obj is not Stage
             and obj.__module__ == module.__name__]
    if len(found) != 1:
        raise ImportError(f"stages.{module_name} must define exactly one Stage subclass")
    cls = found[0]
    if cls.name != module_name:
        raise ImportError(f"stages.{module_name} defines a stage named {cls.name!r}")
    return cls


def available_stages() -> list[type[Stage]]:
    """The stage classes present in this installation, in pipeline order."""
    return [_stage_class(name) for name in STAGE_ORDER
            if importlib.util.find_spec(f"stages.{name}") is not None]


def missing_stages() -> list[str]:
    """Names of the stages of ``STAGE_ORDER`` that this version does not have yet."""
    return [name for name in STAGE_ORDER if importlib.util.find_spec(f"stages.{name}") is None]


def stage_configs(stages: Sequence[type[Stage]] | None = None) -> dict[str, type]:
    """Stage name -> its ``Config`` dataclass (default: the stages of this installation)."""
    return {s.name: s.Config for s in (available_stages() if stages is None else stages)}


def load_settings(config_files: Sequence[str | Path] = (), overrides: Sequence[str] = (), *,
                  stages: Sequence[type[Stage]] | None = None,
                  default_file: str | Path | None = _config.DEFAULT_CONFIG) -> _config.Settings:
    """:func:`pipeline.core.config.load_settings` with the sections of ``stages`` (default:
    this installation's)."""
    return _config.load_settings(config_files, overrides, stage_configs=stage_configs(stages),
                                 default_file=default_file)


def settings_from_dict(doc: Mapping[str, Any], *, source: str,
                       stages: Sequence[type[Stage]] | None = None) -> _config.Settings:
    """:func:`pipeline.core.config.settings_from_dict` with the sections of ``stages``."""
    return _config.settings_from_dict(doc, source=source, stage_configs=stage_configs(stages))
