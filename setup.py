"""Build hook: the wheel carries the repository's ``configs/`` and ``data/`` as package data.

The metadata is in ``pyproject.toml``. The two folders stay at the top of the repository; when
a wheel is built they are copied under ``pipeline/_resources/`` in it, where
``pipeline.core.config.resource_root`` finds them through ``importlib.resources``. An editable
install copies nothing: it reads them from the checkout. ``MANIFEST.in`` puts them in the sdist,
so a wheel built from the sdist has them too.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
#: The top-level folders that become package data, and where they go in the wheel.
RESOURCES = ("configs", "data")
TARGET = Path("pipeline", "_resources")
SKIP = shutil.ignore_patterns("__pycache__", "*.pyc", ".*")


class BuildPyWithResources(build_py):
    """``build_py`` that also copies :data:`RESOURCES` under :data:`TARGET` of the build."""

    def run(self) -> None:
        editable = getattr(self, "editable_mode", False)
        if not editable:  # a module removed from the source leaves no copy in the wheel
            for package in ("pipeline", "stages"):
                shutil.rmtree(Path(self.build_lib) / package, ignore_errors=True)
        super().run()
        if editable:
            return
        for name in RESOURCES:
            source = HERE / name
            if not source.is_dir():
                raise SystemExit(f"setup.py: {source}: missing (the wheel needs it)")
            target = Path(self.build_lib) / TARGET / name
            if target.exists():
                shutil.rmtree(target)
            shutil.copytree(source, target, ignore=SKIP)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if getattr(self, "editable_mode", False):
            return outputs
        root = Path(self.build_lib) / TARGET
        return outputs + [str(p) for p in sorted(root.rglob("*")) if p.is_file()]


setup(cmdclass={"build_py": BuildPyWithResources})
