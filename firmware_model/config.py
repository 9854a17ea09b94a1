"""The one configuration loader: TOML tables to typed, frozen dataclasses, every key checked.

Scenarios (``sitl.scenario``), link profiles (``sitl.links.profile``), the ground station's
configuration (``gcs.app.GcsConfig``) and formation mission files
(``gcs.operator.mission_file``) are dataclasses loaded by :func:`from_table`:

* every key of the table must be a field (``<key>: unknown key (did you mean ...?)``);
  a field without a default must be there (``<key>: missing``);
* every value is converted to its field's annotation: ``float`` (a finite number within
  the int64 range of TOML, not a bool), ``int`` (an integer, not a float), ``bool``,
  ``str``, nested dataclasses (tables), ``tuple[X, ...]`` (arrays), ``dict[str, X]``
  (tables), ``X | None`` (as X: TOML has no null); a field may name its own converter
  (:func:`converted`) or be kept out of files (:func:`internal`);
* the dataclass checks itself on construction (``__post_init__``): the ranges of its
  :func:`bounded` and :func:`choice` fields (:func:`check_fields`), then its rules.

Every error is a :class:`ConfigError` whose ``key`` is the dotted path of the bad value
(array items 1-based, as ``--set`` names them) and whose message is ``"<key>: <problem>"``;
a reader adds its file (and, for mission files, the line of the key). The loader reads no
file: its callers own their I/O (size caps, encodings), this module only converts tables.

Why not msgspec (which converts dicts to typed Structs): its Structs do not validate on
construction, so the objects built in code (CLI flags, the web view's form, tests) would
need these checks anyway, and its messages (``Expected `float` >= 0.0 - at
`$.followers[1].lane_m```) would have to be translated to the keys the ``--set``
overrides and the documentation use. One loader that checks on construction gives both
paths the same rules.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import sys
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from firmware_model.ranges import Range

INT64 = 2**63
"""TOML integers are 64-bit (tomllib reads larger ones too: refused here)."""
Converter = Callable[[Any, str], Any]


class ConfigError(ValueError):
    """A configuration value is wrong: ``key`` names it, ``problem`` says why."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}" if key else problem)
        self.key = key
        self.problem = problem

    def within(self, prefix: str) -> ConfigError:
        """The same error, for a table found at ``prefix``."""
        return ConfigError(join(prefix, self.key), self.problem)


def join(prefix: str, key: str) -> str:
    """``prefix.key`` (either may be empty)."""
    return f"{prefix}.{key}" if prefix and key else prefix or key


def magnitude(value: int) -> str:
    """An integer too large for a field, for a message (``2.13599e+96``, ``123456789012...``)."""
    return f"{value:.6g}" if abs(value) < 1e300 else f"{str(value)[:12]}..."


def short(value: object) -> str:
    """A value for a message: at most about 40 characters."""
    if isinstance(value, float):
        return f"{value:.6g}" if abs(value) < 1e300 or not math.isfinite(value) else repr(value)
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


# ---------------------------------------------------------------- field declarations


def bounded(
    low: float,
    high: float,
    default: Any = dataclasses.MISSING,
    *,
    low_open: bool = False,
    unit: str = "",
    integer: bool = False,
) -> Any:
    """A numeric field whose value must lie in a :class:`Range` (``check_fields``)."""
    rule = Range(low, high, integer=integer, low_open=low_open, unit=unit)
    return dataclasses.field(default=default, metadata={"range": rule})


def choice(*values: str, default: str) -> Any:
    """A string field that must be one of ``values`` (``check_fields``)."""
    return dataclasses.field(default=default, metadata={"choices": values})


def converted(convert: Converter, **field_kwargs: Any) -> Any:
    """A field whose table value ``convert(value, key)`` turns into the field's value."""
    return dataclasses.field(metadata={"convert": convert}, **field_kwargs)


def internal(**field_kwargs: Any) -> Any:
    """A field a table cannot set (set in code only)."""
    return dataclasses.field(metadata={"config": False}, **field_kwargs)


def field_range(cls: type, name: str) -> Range | None:
    """The range of a :func:`bounded` field (for documentation and tests)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get("range")
    raise KeyError(name)


_PLAIN: dict[object, tuple[type, str]] = {
    "bool": (bool, "true or false"),
    bool: (bool, "true or false"),
    "str": (str, "a string"),
    str: (str, "a string"),
}
"""Field annotations whose values ``check_fields`` checks by type."""


def check_fields(obj: object) -> None:
    """Check ``obj``'s :func:`bounded` and :func:`choice` fields (ConfigError naming the
    field); call it first in ``__post_init__``."""
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        rule = f.metadata.get("range")
        choices = f.metadata.get("choices")
        kind = _PLAIN.get(f.type)
        if kind is not None and not isinstance(getattr(obj, f.name), kind[0]):
            raise ConfigError(f.name, f"expected {kind[1]}, got {short(getattr(obj, f.name))}")
        if rule is None and choices is None:
            continue
        value = getattr(obj, f.name)
        if choices is not None:
            if value not in choices:
                allowed = ", ".join(repr(c) for c in choices)
                raise ConfigError(f.name, f"must be one of {allowed}, got {short(value)}")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f.name, f"expected a number, got {short(value)}")
        if isinstance(value, int) and not -INT64 <= value < INT64:
            raise ConfigError(f.name, f"{magnitude(value)} is out of range")
        problem = rule.problem(float(value)) if rule is not None else None
        if problem is not None:
            raise ConfigError(f.name, problem)


def check_ranges(spec: object, prefix: str = "") -> None:
    """:func:`check_fields` of ``spec`` and of every dataclass (and tuple of them) it holds,
    errors naming the dotted key."""
    try:
        check_fields(spec)
    except ConfigError as exc:
        raise exc.within(prefix) from None
    for f in dataclasses.fields(spec):  # type: ignore[arg-type]
        value = getattr(spec, f.name)
        key = join(prefix, f.name)
        if dataclasses.is_dataclass(value):
            check_ranges(value, key)
        elif isinstance(value, tuple):
            for n, item in enumerate(value, start=1):
                if dataclasses.is_dataclass(item):
                    check_ranges(item, f"{key}.{n}")


# ---------------------------------------------------------------- conversion


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """The table of TOML ``text``; ConfigError ``"<source>: <what and line>"``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, str(exc)) from None
    except RecursionError:
        raise ConfigError(source, "arrays or tables nested too deeply") from None


def number(value: Any, key: str) -> float:
    """A finite float (not a bool, an int within int64)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, f"expected a number, got {short(value)}")
    if isinstance(value, int) and not -INT64 <= value < INT64:
        raise ConfigError(key, f"{magnitude(value)} is out of range")
    if not math.isfinite(value):
        raise ConfigError(key, f"must be finite, got {value!r}")
    return float(value)


def integer(value: Any, key: str) -> int:
    """An int within int64 (not a bool, not a float)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(key, f"expected an integer, got {short(value)}")
    if not -INT64 <= value < INT64:
        raise ConfigError(key, f"{magnitude(value)} is out of range")
    return value


def table(value: Any, key: str) -> Mapping[str, Any]:
    """A table (a mapping)."""
    if not isinstance(value, Mapping):
        raise ConfigError(key, f"expected a table, got {short(value)}")
    return value


def convert(value: Any, hint: Any, key: str) -> Any:
    """``value`` (from TOML) as the annotation ``hint``; ConfigError naming ``key``."""
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return from_table(hint, value, key)
    if hint is float:
        return number(value, key)
    if hint is int:
        return integer(value, key)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {short(value)}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {short(value)}")
        return value
    if hint is Any:
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise ConfigError(key, f"expected an array, got {short(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(v, args[0], f"{key}.{n}") for n, v in enumerate(value, start=1))
        if len(args) != len(value):
            raise ConfigError(key, f"expected an array of {len(args)}, got {short(value)}")
        return tuple(
            convert(v, a, f"{key}.{n}")
            for n, (v, a) in enumerate(zip(value, args, strict=True), start=1)
        )
    if origin in (dict, Mapping, typing.get_origin(Mapping[str, Any])):
        _, item = typing.get_args(hint) or (str, Any)
        return {str(k): convert(v, item, join(key, str(k))) for k, v in table(value, key).items()}
    if isinstance(hint, types.UnionType) or origin is typing.Union:
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(options) == 1:
            return convert(value, options[0], key)
    raise ConfigError(key, f"no conversion to {hint}")  # a programming error, named


def from_table(cls: type, data: Any, key: str = "") -> Any:
    """An instance of the dataclass ``cls`` from a table (module docstring); a class with a
    ``from_config(data, key)`` classmethod builds itself (a table of its own layout)."""
    custom = cls.__dict__.get("from_config")
    if custom is not None:
        return custom.__get__(None, cls)(data, key)
    data = table(data, key)
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.metadata.get("config", True)]
    names = [f.name for f in fields]
    for name in data:
        if name not in names:
            raise ConfigError(join(key, str(name)), unknown_key(str(name), names))
    kwargs = {}
    for f in fields:
        where = join(key, f.name)
        if f.name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(where, "missing")
            continue
        own = f.metadata.get("convert")
        value = data[f.name]
        if own is not None:
            kwargs[f.name] = own(value, where)
        else:
            kwargs[f.name] = convert(value, hints[f.name], where)
    return construct(cls, kwargs, key)


def construct(cls: type, kwargs: Mapping[str, Any], key: str = "") -> Any:
    """``cls(**kwargs)``; its own check's error (ValueError) named within ``key``."""
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise exc.within(key) from None
    except ValueError as exc:
        raise ConfigError(key, str(exc)) from None


def unknown_key(name: str, known: list[str]) -> str:
    """``unknown key`` with the closest known key, or the known keys."""
    close = difflib.get_close_matches(name, known, n=1)
    if close:
        return f"unknown key (did you mean {close[0]!r}?)"
    return f"unknown key (known: {', '.join(known)})"


def to_toml(obj: object) -> str:
    """A flat dataclass as TOML lines (round-trips through :func:`from_table`)."""
    lines = []
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, str):
            text = '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
        else:
            text = repr(value)
        lines.append(f"{f.name} = {text}")
    return "\n".join(lines) + "\n"
