"""The pipeline stages, one module each, in their fixed order.

``STAGE_ORDER`` is the order of CONVENTIONS; :func:`available_stages` returns the stage classes
of this installation in that order (a stage whose module is not part of this version is
simply not in the list, and the pipeline ends before it).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect

from pipeline.stage import Stage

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
