"""The FC's emulated flash: parameter and mission files (JSON), written atomically.

A write goes to a temporary file in the same directory, is flushed and fsynced, replaces the
old file with ``os.replace`` (atomic on POSIX and Windows) and the directory is fsynced, so
a crash at any point leaves either the old or the new file, never a mix.

Loading is forgiving: a missing file means defaults; a corrupt file (not JSON, wrong shape)
is moved aside to ``<name>.corrupt`` and defaults are used; unknown parameter names and
invalid values are ignored one by one. Every such event is logged and counted in the
returned report.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from firmware_model.mission import MissionItem, validate_mission
from firmware_model.params import ParamDef

log = logging.getLogger(__name__)

PARAMS_FORMAT = "formation-fc-params"
MISSION_FORMAT = "formation-fc-mission"
FORMAT_VERSION = 1


def param_file(flash_dir: Path | str, sysid: int) -> Path:
    """Path of vehicle ``sysid``'s parameter file in ``flash_dir``."""
    return Path(flash_dir) / f"fc{sysid}_params.json"


def mission_file(flash_dir: Path | str, sysid: int) -> Path:
    """Path of vehicle ``sysid``'s mission file in ``flash_dir``."""
    return Path(flash_dir) / f"fc{sysid}_mission.json"


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # e.g. Windows cannot open directories
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_json(path: Path, data: object) -> None:
    """Write ``data`` as JSON to ``path`` atomically (temp file, fsync, replace, fsync dir)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False) + "\n"
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
    _fsync_dir(path.parent)


def _move_aside(path: Path, why: str) -> None:
    target = path.with_name(path.name + ".corrupt")
    log.warning("flash file %s is corrupt (%s); moved to %s, using defaults", path, why, target)
    try:
        os.replace(path, target)
    except OSError as exc:
        log.error("cannot move corrupt flash file %s aside: %s", path, exc)


def read_json_document(path: Path, fmt: str) -> dict | None:
    """The document's payload dict, or None if missing or corrupt (corrupt: moved aside)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        _move_aside(Path(path), str(exc))
        return None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        _move_aside(Path(path), f"invalid JSON: {exc}")
        return None
    if not isinstance(data, dict) or data.get("format") != fmt:
        _move_aside(Path(path), f"not a {fmt} document")
        return None
    return data


@dataclass
class ParamLoadReport:
    """What a parameter load found."""

    values: dict[str, float]
    unknown: list[str] = field(default_factory=list)
    invalid: list[str] = field(default_factory=list)
    corrupt: bool = False
    missing: bool = False

    @property
    def ignored(self) -> int:
        return len(self.unknown) + len(self.invalid)


class ParamFlash:
    """One vehicle's parameter file: defaults overlaid with the stored, valid values."""

    def __init__(self, path: Path, table: Sequence[ParamDef]) -> None:
        self.path = Path(path)
        self._table = {p.name: p for p in table}

    def defaults(self) -> dict[str, float]:
        return {name: float(p.default) for name, p in self._table.items()}

    def load(self) -> ParamLoadReport:
        """Read the file; never raises for bad content."""
        report = ParamLoadReport(values=self.defaults())
        existed = self.path.exists()
        document = read_json_document(self.path, PARAMS_FORMAT)
        if document is None:
            report.missing = not existed
            report.corrupt = existed
            return report
        stored = document.get("params")
        if not isinstance(stored, dict):
            _move_aside(self.path, "no 'params' object")
            report.corrupt = True
            return report
        for name, value in stored.items():
            definition = self._table.get(name)
            if definition is None:
                log.warning("%s: unknown parameter %r ignored", self.path, name)
                report.unknown.append(name)
                continue
            try:
                report.values[name] = definition.validate(value)
            except ValueError as exc:
                log.warning("%s: invalid stored value ignored: %s", self.path, exc)
                report.invalid.append(name)
        return report

    def save(self, values: Mapping[str, float]) -> None:
        """Store every parameter (atomic)."""
        params = {name: float(values[name]) for name in self._table if name in values}
        bad = [n for n, v in params.items() if not math.isfinite(v)]
        if bad:
            raise ValueError(f"non-finite parameter values: {bad}")
        atomic_write_json(
            self.path, {"format": PARAMS_FORMAT, "version": FORMAT_VERSION, "params": params}
        )


@dataclass
class MissionLoadReport:
    """What a mission load found."""

    items: tuple[MissionItem, ...] = ()
    corrupt: bool = False
    rejected: str = ""
    """Why a readable stored mission was discarded (invalid item), else empty."""


class MissionFlash:
    """One vehicle's mission file. A stored mission is used whole or not at all."""

    def __init__(self, path: Path, capacity: int) -> None:
        self.path = Path(path)
        self.capacity = capacity

    def load(self) -> MissionLoadReport:
        existed = self.path.exists()
        document = read_json_document(self.path, MISSION_FORMAT)
        if document is None:
            return MissionLoadReport(corrupt=existed)
        raw = document.get("items")
        try:
            if not isinstance(raw, list):
                raise TypeError("'items' is not a list")
            items = tuple(MissionItem.from_dict(entry) for entry in raw)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            _move_aside(self.path, f"unreadable item: {exc}")
            return MissionLoadReport(corrupt=True)
        check = validate_mission(items, self.capacity)
        if not check.ok:
            log.warning("%s: stored mission discarded: %s", self.path, check.reason)
            return MissionLoadReport(rejected=check.reason)
        return MissionLoadReport(items=items)

    def save(self, items: Sequence[MissionItem]) -> None:
        atomic_write_json(
            self.path,
            {
                "format": MISSION_FORMAT,
                "version": FORMAT_VERSION,
                "items": [item.to_dict() for item in items],
            },
        )
