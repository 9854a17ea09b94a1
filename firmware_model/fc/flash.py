"""The FC's flash: parameter, mission and signing documents (JSON) behind :class:`Flash`.

The FC software sees its non-volatile storage only as named byte documents (``Flash``): the
SITL's file-backed flash (``sitl.runtime.flash_files.FileFlash``, an atomic file per
document) or :class:`MemoryFlash` (tests). A store writes a document atomically (a crash
leaves the old or the new bytes, never a mix) and can move a corrupt one aside.

Loading first removes what an interrupted write of the document left behind
(``Flash.remove_stale``: a write killed between creating its temporary file and replacing
the document leaves that file; the document itself is the old or the new one). Loading is
forgiving: a missing document means defaults; a corrupt one (unreadable, not
JSON, wrong shape) is moved aside and defaults are used; unknown parameter names and invalid
values are ignored one by one. Every such event is logged and counted in the returned
report.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from firmware_model.mavlink.signing import MAX_TIMESTAMP, SigningKey
from firmware_model.mission import MissionItem, validate_mission
from firmware_model.params import ParamDef

log = logging.getLogger(__name__)

PARAMS_FORMAT = "formation-fc-params"
MISSION_FORMAT = "formation-fc-mission"
SIGNING_FORMAT = "formation-fc-signing"
FORMAT_VERSION = 1


def param_document(sysid: int) -> str:
    """Name of vehicle ``sysid``'s parameter document."""
    return f"fc{sysid}_params.json"


def mission_document(sysid: int) -> str:
    """Name of vehicle ``sysid``'s mission document."""
    return f"fc{sysid}_mission.json"


def signing_document(sysid: int) -> str:
    """Name of vehicle ``sysid``'s signing document (key and last timestamp)."""
    return f"fc{sysid}_signing.json"


class Flash(Protocol):
    """An FC's non-volatile storage: named byte documents."""

    def read(self, name: str) -> bytes | None:
        """The document's bytes; None if there is none; OSError if it cannot be read."""
        ...

    def write(self, name: str, data: bytes) -> None:
        """Replace the document atomically; OSError if it could not be written."""
        ...

    def move_aside(self, name: str, why: str) -> None:
        """Keep a corrupt document for inspection (logged); afterwards there is none."""
        ...

    def describe(self, name: str) -> str:
        """Where the document lives, for log messages."""
        ...

    def remove_stale(self, name: str) -> int:
        """Delete what interrupted writes of this document (only this one) left behind;
        the number of leftovers removed."""
        ...


class MemoryFlash:
    """A :class:`Flash` in memory (tests, or an FC without persistence)."""

    def __init__(self, documents: Mapping[str, bytes] | None = None) -> None:
        self.documents: dict[str, bytes] = dict(documents or {})
        self.writes = 0

    def read(self, name: str) -> bytes | None:
        return self.documents.get(name)

    def write(self, name: str, data: bytes) -> None:
        self.documents[name] = bytes(data)
        self.writes += 1

    def move_aside(self, name: str, why: str) -> None:
        log.warning("flash document %s is corrupt (%s); kept as %s.corrupt", name, why, name)
        data = self.documents.pop(name, None)
        if data is not None:
            self.documents[name + ".corrupt"] = data

    def describe(self, name: str) -> str:
        return f"memory:{name}"

    def remove_stale(self, name: str) -> int:
        return 0  # a write to memory cannot be interrupted half-way


def encode_document(data: object) -> bytes:
    """A document's stored bytes: indented, sorted JSON (strict: no NaN), one newline."""
    return (json.dumps(data, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def read_document(flash: Flash, name: str, fmt: str) -> tuple[bool, dict[str, Any] | None]:
    """(stored, payload): whether the document exists, and its payload dict (None if missing
    or corrupt; a corrupt one is moved aside). Leftovers of interrupted writes of the
    document are removed first (logged)."""
    try:
        stale = flash.remove_stale(name)
    except OSError as exc:
        log.warning("cannot remove leftovers of interrupted writes of %s: %s", name, exc)
    else:
        if stale:
            log.warning(
                "%s: removed %d leftover(s) of interrupted writes", flash.describe(name), stale
            )
    try:
        raw = flash.read(name)
        if raw is None:
            return False, None
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        flash.move_aside(name, str(exc))
        return True, None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        flash.move_aside(name, f"invalid JSON: {exc}")
        return True, None
    if not isinstance(data, dict) or data.get("format") != fmt:
        flash.move_aside(name, f"not a {fmt} document")
        return True, None
    return True, data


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
    """One vehicle's parameter document: defaults overlaid with the stored, valid values."""

    def __init__(self, flash: Flash, sysid: int, table: Sequence[ParamDef]) -> None:
        self.flash = flash
        self.name = param_document(sysid)
        self._table = {p.name: p for p in table}

    def defaults(self) -> dict[str, float]:
        return {name: float(p.default) for name, p in self._table.items()}

    def load(self) -> ParamLoadReport:
        """Read the document; never raises for bad content."""
        report = ParamLoadReport(values=self.defaults())
        existed, document = read_document(self.flash, self.name, PARAMS_FORMAT)
        where = self.flash.describe(self.name)
        if document is None:
            report.missing = not existed
            report.corrupt = existed
            return report
        stored = document.get("params")
        if not isinstance(stored, dict):
            self.flash.move_aside(self.name, "no 'params' object")
            report.corrupt = True
            return report
        for name, value in stored.items():
            definition = self._table.get(name)
            if definition is None:
                log.warning("%s: unknown parameter %r ignored", where, name)
                report.unknown.append(name)
                continue
            try:
                report.values[name] = definition.validate(value)
            except ValueError as exc:
                log.warning("%s: invalid stored value ignored: %s", where, exc)
                report.invalid.append(name)
        return report

    def save(self, values: Mapping[str, float]) -> None:
        """Store every parameter (atomic)."""
        params = {name: float(values[name]) for name in self._table if name in values}
        bad = [n for n, v in params.items() if not math.isfinite(v)]
        if bad:
            raise ValueError(f"non-finite parameter values: {bad}")
        document = {"format": PARAMS_FORMAT, "version": FORMAT_VERSION, "params": params}
        self.flash.write(self.name, encode_document(document))


@dataclass
class MissionLoadReport:
    """What a mission load found."""

    items: tuple[MissionItem, ...] = ()
    corrupt: bool = False
    rejected: str = ""
    """Why a readable stored mission was discarded (invalid item), else empty."""


class MissionFlash:
    """One vehicle's mission document. A stored mission is used whole or not at all."""

    def __init__(self, flash: Flash, sysid: int, capacity: int) -> None:
        self.flash = flash
        self.name = mission_document(sysid)
        self.capacity = capacity

    def load(self) -> MissionLoadReport:
        existed, document = read_document(self.flash, self.name, MISSION_FORMAT)
        if document is None:
            return MissionLoadReport(corrupt=existed)
        raw = document.get("items")
        try:
            if not isinstance(raw, list):
                raise TypeError("'items' is not a list")
            items = tuple(MissionItem.from_dict(entry) for entry in raw)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            self.flash.move_aside(self.name, f"unreadable item: {exc}")
            return MissionLoadReport(corrupt=True)
        check = validate_mission(items, self.capacity)
        if not check.ok:
            log.warning(
                "%s: stored mission discarded: %s", self.flash.describe(self.name), check.reason
            )
            return MissionLoadReport(rejected=check.reason)
        return MissionLoadReport(items=items)

    def save(self, items: Sequence[MissionItem]) -> None:
        document = {
            "format": MISSION_FORMAT,
            "version": FORMAT_VERSION,
            "items": [item.to_dict() for item in items],
        }
        self.flash.write(self.name, encode_document(document))


@dataclass
class SigningRecord:
    """What the signing document holds: the key (None: signing off) and the last timestamp
    the FC signed with (a floor for its clock at the next boot)."""

    key: SigningKey | None = None
    timestamp: int = 0
    corrupt: bool = False
    """The document existed but could not be read (it was moved aside)."""


class SigningFlash:
    """One vehicle's signing document (written atomically, like every flash document)."""

    def __init__(self, flash: Flash, sysid: int) -> None:
        self.flash = flash
        self.name = signing_document(sysid)

    def load(self) -> SigningRecord:
        """The stored record; never raises for bad content (a corrupt one is moved aside and
        reported as ``corrupt``, with no key)."""
        existed, document = read_document(self.flash, self.name, SIGNING_FORMAT)
        if document is None:
            return SigningRecord(corrupt=existed)
        raw_key, stamp = document.get("key"), document.get("timestamp")
        try:
            if isinstance(stamp, bool) or not isinstance(stamp, int):
                raise ValueError("'timestamp' is not an integer")
            if not 0 <= stamp <= MAX_TIMESTAMP:
                raise ValueError(f"'timestamp' {stamp} is outside 0..2^48-1")
            if raw_key is not None and not isinstance(raw_key, str):
                raise ValueError("'key' is not a string")
            key = None if raw_key is None else SigningKey.from_hex(raw_key)
        except ValueError as exc:
            self.flash.move_aside(self.name, str(exc))
            return SigningRecord(corrupt=True)
        return SigningRecord(key=key, timestamp=stamp)

    def save(self, key: SigningKey | None, timestamp: int) -> None:
        """Store the key and timestamp (atomic; OSError if the flash could not be written)."""
        if not 0 <= timestamp <= MAX_TIMESTAMP:
            raise ValueError(f"signing timestamp {timestamp} is outside 0..2^48-1")
        document = {
            "format": SIGNING_FORMAT,
            "version": FORMAT_VERSION,
            "key": None if key is None else key.hex(),
            "timestamp": int(timestamp),
        }
        self.flash.write(self.name, encode_document(document))
