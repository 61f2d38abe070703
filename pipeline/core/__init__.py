"""Core: the errors a user sees, the typed configuration, and chi-square quantiles.

Owns: ``errors`` (``SelenofixError``, ``InputError``, ``ConfigError``, ``StageError``),
``config`` (sections, layered YAML, ``--set``, the project's default paths and the Moon's
radius), ``chisquare`` (quantiles without scipy at import time).
May import: the standard library, numpy, PyYAML. Nothing else of ``pipeline``.
"""
