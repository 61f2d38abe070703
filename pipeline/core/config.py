"""Layered, typed configuration.

Layers, the last one wins: the typed defaults of each section (dataclasses), then
``configs/default.yaml`` (which must say the same), then each ``--config FILE`` in order, then each
``--set section.key=value``. Every section is validated into a frozen dataclass: an unknown
section or key, a value of the wrong type, a number outside the interval that the section's
``RANGES`` gives for its key, or a pair of its ``ORDERED`` keys out of order, raises
:class:`~pipeline.core.errors.ConfigError` naming the key and the file (or ``--set``) it came from.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import os
import re
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal, Union, get_args, get_origin

import yaml

from pipeline.core.errors import ConfigError, InputError

#: The checkout's root (where ``configs/`` and ``data/`` are in the repository).
PROJECT_ROOT = Path(__file__).resolve().parents[2]
#: Environment variable naming a folder laid out like ``data/`` (``dem/``, ``catalogue/``, ...)
#: whose files take the place of the bundled ones: see :func:`resolve_resource`.
DATA_ENV = "SELENOFIX_DATA"


def resource_root() -> Path:
    """The folder that holds the bundled ``configs/`` and ``data/``.

    In an installed wheel they are package data, ``pipeline/_resources/`` (``setup.py`` copies
    them there when it builds the wheel), found through :mod:`importlib.resources`; in the
    checkout (or an editable install) they are the repository's top-level folders.
    """
    packaged = importlib.resources.files("pipeline") / "_resources"
    if packaged.is_dir():
        return Path(str(packaged))
    return PROJECT_ROOT


def resource_path(relative: str | Path) -> Path:
    """A bundled file or folder, by its path in the repository (``"configs/default.yaml"``,
    ``"data/dem/LDEM_4.LBL"``); it need not exist (the caller's error then names it)."""
    return resource_root() / relative


DEFAULT_CONFIG = resource_path("configs/default.yaml")

#: Radius of the Moon sphere, km (IAU 2015, the LOLA reference sphere): the default of
#: ``body.radius_km`` and the reference of every height (CONVENTIONS).
R_MOON_KM = 1737.4


@dataclass(frozen=True)
class BodyConfig:
    """The body: the Moon as a sphere (CONVENTIONS)."""

    radius_km: float = R_MOON_KM
    seed_unit_radius_km: float = 1738.1

    RANGES: ClassVar[dict[str, str]] = {"radius_km": "(0, inf)",
                                        "seed_unit_radius_km": "(0, inf)"}


@dataclass(frozen=True)
class CatalogueConfig:
    """The reference crater catalogue."""

    path: str = "data/catalogue/unified.parquet"


@dataclass(frozen=True)
class DemConfig:
    """The digital elevation model and the area where its heights are trusted."""

    path: str = "data/dem/LDEM_4.LBL"
    lon_limit_deg: float = 180.0
    lat_limit_deg: float = 90.0

    RANGES: ClassVar[dict[str, str]] = {"lon_limit_deg": "(0, 180]", "lat_limit_deg": "(0, 90]"}


#: The bundled DEM and catalogue (the files the configuration's defaults name).
DEFAULT_DEM = resource_path(DemConfig.path)
DEFAULT_CATALOGUE = resource_path(CatalogueConfig.path)


#: Sections that every configuration has, beside one per stage.
CORE_SECTIONS: dict[str, type] = {
    "body": BodyConfig,
    "catalogue": CatalogueConfig,
    "dem": DemConfig,
}


@dataclass(frozen=True)
class Settings:
    """The fully resolved configuration.

    Attributes
    ----------
    sections : Mapping of str to dataclass instance
        ``body``, ``catalogue``, ``dem`` and one per stage.
    sources : tuple of str
        The files and overrides applied, in order.
    """

    sections: Mapping[str, Any]
    sources: tuple[str, ...] = ()

    @property
    def body(self) -> BodyConfig:
        return self.sections["body"]

    @property
    def catalogue(self) -> CatalogueConfig:
        return self.sections["catalogue"]

    @property
    def dem(self) -> DemConfig:
        return self.sections["dem"]

    def section(self, name: str) -> Any:
        """The typed config of a section (a stage's name, ``body``, ``dem``, ``catalogue``)."""
        return self.sections[name]

    def section_dict(self, name: str) -> dict[str, Any]:
        """A section as plain JSON-able data (:func:`plain_config`: what enters a stage key)."""
        return plain_config(self.sections[name])

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Every section as plain data, in a fixed order (what is saved with a run)."""
        return {name: self.section_dict(name) for name in self.sections}


def plain_config(section: Any) -> dict[str, Any]:
    """A typed config section as plain JSON-able data: tuples as lists, an infinite number as
    the string ``"inf"`` or ``"-inf"`` (JSON has no infinity; the loader reads them back as
    numbers). What stages write as their ``config`` and what enters a stage key."""
    return _plain(dataclasses.asdict(section))


def _plain(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):  # JSON has no infinity
        return "inf" if value > 0 else "-inf"
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def resolve_resource(path: str | Path, *, environ: Mapping[str, str] | None = None) -> Path:
    """Resolve a path named in the configuration (``dem.path``, ``catalogue.path``, ...).

    An absolute path is kept. A relative one is the first that exists of

    1. the folder named by ``SELENOFIX_DATA`` (:data:`DATA_ENV`), the path's leading ``data/``
       dropped: ``data/dem/LDEM_4.LBL`` is ``$SELENOFIX_DATA/dem/LDEM_4.LBL``;
    2. the current directory;
    3. the bundled resources (:func:`resource_path`: the installed package's data, or the
       checkout's ``data/`` and ``configs/``); where nothing exists this is the answer, so
       the caller's error names the bundled place.

    Parameters
    ----------
    path : str or Path
        The path as the configuration says it.
    environ : Mapping of str to str, optional
        The environment to read :data:`DATA_ENV` from (default ``os.environ``).

    Returns
    -------
    Path
        Absolute.
    """
    p = Path(path).expanduser()
    if p.is_absolute():
        return p.resolve()
    data_dir = (os.environ if environ is None else environ).get(DATA_ENV)
    if data_dir:
        inside = Path(*p.parts[1:]) if p.parts[:1] == ("data",) else p
        if inside.parts and (candidate := Path(data_dir).expanduser() / inside).exists():
            return candidate.resolve()
    if p.exists():
        return p.resolve()
    return resource_path(p).resolve()


def _type_name(tp: Any) -> str:
    if get_origin(tp) is Literal:
        return " | ".join(repr(a) for a in get_args(tp))
    return getattr(tp, "__name__", str(tp))


#: Text a float key takes as a number: a decimal with an exponent, or inf.
_FLOAT_TEXT = re.compile(r"[-+]?((\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|inf)", re.IGNORECASE)


#: The largest integer an int key takes (64-bit signed).
MAX_INT = 2**63 - 1


def _coerce(value: Any, tp: Any, key: str, source: str) -> Any:
    """Check ``value`` against the annotation ``tp``; convert ints to floats and lists to tuples."""

    def bad() -> ConfigError:
        return ConfigError(source, f"key '{key}' must be {_type_name(tp)}, got {value!r}")

    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin is Literal:
        if value not in get_args(tp) or isinstance(value, bool) != any(
                isinstance(a, bool) for a in get_args(tp) if a == value):
            raise bad()
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key, source)
            except ConfigError:
                continue
        raise bad()
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise bad()
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(source, f"key '{key}' must have {len(args)} items, got {value!r}")
            items = [_coerce(v, a, key, source) for v, a in zip(value, args, strict=True)]
        else:
            item_tp = args[0] if args else Any
            items = [_coerce(v, item_tp, key, source) for v in value]
        return tuple(items) if origin is tuple else items
    if tp is bool:
        if not isinstance(value, bool):
            raise bad()
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
        if abs(value) > MAX_INT:  # numpy and the range checks take 64-bit integers
            raise ConfigError(source, f"key '{key}' is too large an integer (over 2**63 - 1)")
        return value
    if tp is float:
        if isinstance(value, str) and _FLOAT_TEXT.fullmatch(value.strip()):
            # YAML 1.1 (PyYAML) reads 1e-9 and 1e6 as text (it wants 1.0e-9, 1.0e+6) and
            # writes infinity .inf, where people type inf
            value = float(value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad()
        try:
            value = float(value)
        except OverflowError:  # an integer of hundreds of digits
            raise ConfigError(source, f"key '{key}' is too large a number") from None
        if value != value:
            raise ConfigError(source, f"key '{key}' is NaN")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise bad()
        return value
    raise ConfigError(source, f"key '{key}' has an unsupported type {tp!r} (a bug in selenofix)")


def parse_interval(text: str) -> tuple[float, float, bool, bool]:
    """``"(0, inf)"``, ``"[0, 1]"`` ... -> (low, high, low included, high included)."""
    t = text.strip()
    try:
        lo, hi = (float(x) for x in t[1:-1].split(","))
    except ValueError:
        raise ValueError(f"not an interval: {text!r}") from None
    if t[0] not in "([" or t[-1] not in ")]" or not lo <= hi:
        raise ValueError(f"not an interval: {text!r}")
    return lo, hi, t[0] == "[", t[-1] == "]"


def in_interval(value: float, text: str) -> bool:
    """Whether a number lies in an interval written as :func:`parse_interval` reads it."""
    lo, hi, lo_in, hi_in = parse_interval(text)
    return (lo < value or (lo_in and value == lo)) and (value < hi or (hi_in and value == hi))


def _layer(source: str) -> int:
    """How late a value's source comes among the layers: defaults file, files, --set."""
    return 3 if source.startswith("--set") else (1 if source == str(DEFAULT_CONFIG) else 2)


def _check_ranges(cls: type, obj: Any, values: Mapping[str, tuple[Any, str]],
                  section: str) -> None:
    """Every number (or item of a tuple of numbers) of ``obj`` inside its ``RANGES`` interval,
    and the first key of each ``ORDERED`` pair not above the second; ConfigError naming the
    key and where its value came from (the latest layer of the keys; the typed default when
    none set them)."""
    def source(*keys: str) -> str:
        given = [values[k][1] for k in keys if k in values]
        return max(given, key=_layer) if given else f"the default of {cls.__name__}"

    for key, interval in getattr(cls, "RANGES", {}).items():
        value = getattr(obj, key)
        items = value if isinstance(value, tuple | list) else (value,)
        for v in items:
            if isinstance(v, int | float) and not isinstance(v, bool) \
                    and not in_interval(float(v), interval):
                raise ConfigError(source(key), f"key '{section}.{key}' must be in {interval}, "
                                               f"got {value!r}")
    for low, high in getattr(cls, "ORDERED", ()):
        a, b = getattr(obj, low), getattr(obj, high)
        if a > b:
            raise ConfigError(source(low, high), f"key '{section}.{low}' ({a!r}) must not "
                                                 f"exceed '{section}.{high}' ({b!r})")


def _build_section(cls: type, values: Mapping[str, tuple[Any, str]], section: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, (value, source) in values.items():
        if key in getattr(cls, "RENAMED", {}):
            raise ConfigError(source, f"key '{section}.{key}' is now "
                                      f"'{section}.{cls.RENAMED[key]}'")
        if key not in fields:
            known = ", ".join(sorted(fields)) or "none"
            raise ConfigError(source, f"unknown key '{section}.{key}' (known: {known})")
        kwargs[key] = _coerce(value, hints[key], f"{section}.{key}", source)
    obj = cls(**kwargs)
    _check_ranges(cls, obj, values, section)
    return obj


def read_config_file(path: str | Path) -> dict[str, Any]:
    """A configuration YAML file (loaded safely) as ``{section: {key: value}}``; ConfigError
    naming the file when it is missing, not YAML, or not a mapping of sections."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "config file not found")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        first = str(exc).splitlines()[0]
        raise ConfigError(path, f"not valid YAML ({first})") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ConfigError(path, "a config file must be a mapping of sections")
    for section, body in doc.items():
        if body is not None and not isinstance(body, dict):
            raise ConfigError(path, f"section '{section}' must be a mapping of keys")
    return doc


def parse_override(text: str) -> tuple[str, str, Any]:
    """Parse ``section.key=value`` (the value is read as YAML: ``8``, ``true``, ``[1, 2]``)."""
    if "=" not in text:
        raise ConfigError("--set", f"expected section.key=value, got {text!r}")
    lhs, rhs = text.split("=", 1)
    parts = lhs.strip().split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError("--set", f"expected section.key=value, got {text!r}")
    try:
        value = yaml.safe_load(rhs) if rhs.strip() else ""
    except yaml.YAMLError:
        value = rhs
    except (ValueError, RecursionError) as exc:  # an integer of over 4300 digits, deep nesting
        raise ConfigError(f"--set {lhs.strip()}", f"value not read ({exc})"[:200]) from None
    return parts[0], parts[1], value


def load_settings(
    config_files: Sequence[str | Path] = (),
    overrides: Sequence[str] = (),
    *,
    stage_configs: Mapping[str, type],
    default_file: str | Path | None = DEFAULT_CONFIG,
) -> Settings:
    """Resolve the configuration from its layers.

    Parameters
    ----------
    config_files : sequence of path
        ``--config`` files, applied in order after ``configs/default.yaml``.
    overrides : sequence of str
        ``--set section.key=value`` items, applied last.
    stage_configs : mapping of str to type
        Stage name to its ``Config`` dataclass (the stages of this installation:
        :func:`pipeline.run.registry.load_settings`).
    default_file : path or None
        The shipped defaults file (None to skip it, for tests).

    Returns
    -------
    Settings

    Raises
    ------
    ConfigError
        Naming the key and the file (or ``--set``) at fault.
    """
    schema = {**CORE_SECTIONS, **stage_configs}
    values: dict[str, dict[str, tuple[Any, str]]] = {name: {} for name in schema}
    sources: list[str] = []

    def apply(section: str, key: str, value: Any, source: str) -> None:
        if section not in schema:
            known = ", ".join(schema)
            raise ConfigError(source, f"unknown section '{section}' (known: {known})")
        values[section][key] = (value, source)

    files = ([Path(default_file)] if default_file is not None else []) + [
        Path(f) for f in config_files]
    for path in files:
        for section, body in read_config_file(path).items():
            for key, value in (body or {}).items():
                apply(str(section), str(key), value, str(path))
        sources.append(str(path))
    for text in overrides:
        section, key, value = parse_override(text)
        apply(section, key, value, f"--set {section}.{key}")
        sources.append(f"--set {text}")
    sections = {name: _build_section(cls, values[name], name) for name, cls in schema.items()}
    return Settings(sections=sections, sources=tuple(sources))


def settings_from_dict(doc: Mapping[str, Any], *, source: str,
                       stage_configs: Mapping[str, type]) -> Settings:
    """Rebuild Settings from a saved resolved config (``OUT/<image_id>/config.yaml``)."""
    schema = {**CORE_SECTIONS, **stage_configs}
    sections = {}
    for name, cls in schema.items():
        body = doc.get(name) or {}
        if not isinstance(body, Mapping):
            raise InputError(source, f"section '{name}' must be a mapping")
        sections[name] = _build_section(cls, {k: (v, source) for k, v in body.items()}, name)
    return Settings(sections=sections, sources=(source,))


def dump_settings(settings: Settings) -> str:
    """The resolved configuration as YAML text (sections in order, keys as declared)."""
    return yaml.safe_dump(settings.to_dict(), sort_keys=False, default_flow_style=None)
