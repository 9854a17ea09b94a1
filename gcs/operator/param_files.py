"""Parameter files: MAVProxy's ``NAME VALUE`` (.parm) and QGroundControl's tab format.

* MAVProxy / pymavlink ``mavparm`` (``param save`` / ``param load``): one ``NAME VALUE``
  per line (whitespace or a comma between), ``#`` comments.
* QGroundControl (``.params``): ``#`` header lines, then ``sysid<TAB>compid<TAB>NAME<TAB>
  VALUE<TAB>MAV_PARAM_TYPE`` per line.

:func:`read_param_file` reads either (line by line) and checks every entry before anything
is sent: a legal name, a finite number within float32 (what PARAM_SET carries), for a
QGC line's integer type a whole number in its range, no duplicates, and for the parameters
of the control table (``firmware_model.params``) the documented range. Files are read line
by line (lines of at most 4096 characters, at most 65535 parameters). Errors name the file and
line (:class:`ParamFileError`). :func:`diff_params` compares values with defaults.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from firmware_model.params import CONTROL_PARAM_BY_NAME, default_values
from gcs.operator.param_client import wire_value
from gcs.operator.text_lines import file_lines, text_lines

NAME = re.compile(r"^[A-Za-z0-9_]{1,16}$")
QGC_SUFFIXES = (".params",)
MAV_PARAM_TYPES = frozenset(str(t) for t in range(1, 11))
"""MAV_PARAM_TYPE_UINT8 (1) .. REAL64 (10)."""
MAX_PARAMS = 0xFFFF
"""A vehicle has at most this many (PARAM_VALUE's param_count is a uint16)."""


class ParamFileError(ValueError):
    """A parameter file that cannot be used; the message starts with ``file:line:``."""


@dataclass(frozen=True)
class ParamEntry:
    """One parameter of a file, with where it was."""

    name: str
    value: float
    line: int
    param_type: int | None = None
    """MAV_PARAM_TYPE (QGC files only)."""


def _value(text: str, where: str, name: str, param_type: int | None) -> float:
    try:
        value = float(int(text[2:], 16)) if text.lower().startswith("0x") else float(text)
    except (ValueError, OverflowError):
        raise ParamFileError(f"{where}: {name}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ParamFileError(f"{where}: {name}: {text!r} is not finite")
    try:
        wire_value(name, value, param_type)
    except ValueError as exc:
        raise ParamFileError(f"{where}: {exc}") from None
    definition = CONTROL_PARAM_BY_NAME.get(name)
    if definition is not None:
        try:
            definition.validate(value)
        except ValueError as exc:
            raise ParamFileError(f"{where}: {exc}") from None
    return value


def parse_param_text(text: str, source: str = "<params>") -> list[ParamEntry]:
    """Entries of a MAVProxy or QGC parameter text (ParamFileError naming source:line)."""
    return _parse_lines(text_lines(text), source)


def read_param_file(path: Path | str) -> list[ParamEntry]:
    """Entries of a parameter file (either format), read line by line."""
    return _parse_lines(file_lines(path, ParamFileError), str(path))


def _parse_lines(lines: Iterable[tuple[int, str]], source: str) -> list[ParamEntry]:
    entries: list[ParamEntry] = []
    seen: dict[str, int] = {}
    for number, raw in lines:
        where = f"{source}:{number}"
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tabbed = [f for f in line.split("\t") if f.strip()]
        if len(tabbed) == 5:  # QGC: sysid compid name value type
            sysid, compid, name, value_text, type_text = (f.strip() for f in tabbed)
            if not (sysid.isdecimal() and compid.isdecimal() and type_text.isdecimal()):
                raise ParamFileError(
                    f"{where}: QGC line needs sysid, compid, name, value, type; got {line[:80]!r}"
                )
            if type_text not in MAV_PARAM_TYPES:
                raise ParamFileError(
                    f"{where}: {name[:20]}: type {type_text[:20]} is not a MAV_PARAM_TYPE (1-10)"
                )
            param_type: int | None = int(type_text)
        else:
            fields = line.replace(",", " ").split()
            if len(fields) != 2:
                raise ParamFileError(
                    f"{where}: expected NAME VALUE (or QGC's 5 tab-separated fields), "
                    f"got {line[:80]!r}"
                )
            (name, value_text), param_type = fields, None
        if not NAME.match(name):
            raise ParamFileError(
                f"{where}: {name[:40]!r} is not a parameter name (1-16 of A-Z 0-9 _)"
            )
        if name in seen:
            raise ParamFileError(f"{where}: {name} already set on line {seen[name]}")
        if len(entries) == MAX_PARAMS:
            raise ParamFileError(f"{where}: more than {MAX_PARAMS} parameters (param_count)")
        seen[name] = number
        value = _value(value_text, where, name, param_type)
        entries.append(ParamEntry(name, value, number, param_type))
    if not entries:
        raise ParamFileError(f"{source}:1: no parameters in the file")
    return entries


def _number(value: float) -> str:
    return str(int(value)) if value == int(value) and abs(value) < 1e15 else f"{value:.9g}"


def format_mavproxy(values: Mapping[str, float]) -> str:
    """MAVProxy's ``param save`` layout (names padded to 16, sorted), full float32 precision."""
    return "".join(f"{name:<16.16s} {_number(v)}\n" for name, v in sorted(values.items()))


def format_qgc(
    values: Mapping[str, float],
    types: Mapping[str, int],
    sysid: int,
    compid: int = 1,
) -> str:
    """QGroundControl's parameter file, in the vehicle's index order as given."""
    head = [
        f"# Onboard parameters for Vehicle {sysid}",
        "#",
        "# Written by formation param save",
        "#",
        "# Vehicle-Id Component-Id Name Value Type",
    ]
    rows = [
        f"{sysid}\t{compid}\t{name}\t{_number(v)}\t{types.get(name, 9)}"
        for name, v in values.items()
    ]
    return "\n".join(head + rows) + "\n"


def write_param_file(
    path: Path | str,
    values: Mapping[str, float],
    types: Mapping[str, int] | None = None,
    sysid: int = 1,
    fmt: str | None = None,
) -> str:
    """Write ``values``; ``fmt`` mavproxy or qgc (None: qgc for ``.params``, else
    mavproxy). Returns the format used."""
    path = Path(path)
    fmt = fmt or ("qgc" if path.suffix.lower() in QGC_SUFFIXES else "mavproxy")
    if fmt == "qgc":
        text = format_qgc(values, types or {}, sysid)
    elif fmt == "mavproxy":
        text = format_mavproxy(values)
    else:
        raise ValueError(f"parameter file format {fmt!r}: use mavproxy or qgc")
    path.write_text(text)
    return fmt


@dataclass(frozen=True)
class ParamDiff:
    """A parameter whose value differs from the reference (None: not in it)."""

    name: str
    value: float
    reference: float | None


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-6 * max(1.0, abs(a), abs(b))


def diff_params(values: Mapping[str, float], reference: Mapping[str, float]) -> list[ParamDiff]:
    """Parameters of ``values`` that differ from ``reference`` (float32-close values are
    equal) or are missing from it, in ``values``' order."""
    out = []
    for name, value in values.items():
        ref = reference.get(name)
        if ref is None or not _close(value, ref):
            out.append(ParamDiff(name, value, ref))
    return out


def firmware_defaults() -> dict[str, float]:
    """The factory defaults the GCS knows: the control table of ``firmware_model.params``
    (paper scale; a scenario may flash others). The FC's own parameters (FS_*, TKO_*, ...)
    are not in a package the GCS may import: diff against a saved file for those."""
    return default_values()
