"""The SITL's flash hardware: each FC document is a file in the flash directory.

:class:`FileFlash` implements ``firmware_model.fc.flash.Flash``. A write goes to a
temporary file in the same directory, is flushed and fsynced, replaces the old file with
``os.replace`` (atomic on POSIX and Windows) and the directory is fsynced, so a crash at any
point leaves either the old or the new file, never a mix. A corrupt document is renamed to
``<name>.corrupt``. A write killed before its ``os.replace`` leaves its temporary file
``.<name>.<random>.tmp``; :meth:`FileFlash.remove_stale` (called when the FC loads the
document at boot) deletes those of one document only, since the SITL's worker processes
share the directory and another FC may be writing its own at that moment.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

from firmware_model.fc.fc_params import all_params
from firmware_model.fc.flash import ParamFlash, SigningFlash, mission_document, param_document
from firmware_model.mavlink.signing import SigningKey

log = logging.getLogger(__name__)


def param_file(flash_dir: Path | str, sysid: int) -> Path:
    """Path of vehicle ``sysid``'s parameter file in ``flash_dir``."""
    return Path(flash_dir) / param_document(sysid)


def mission_file(flash_dir: Path | str, sysid: int) -> Path:
    """Path of vehicle ``sysid``'s mission file in ``flash_dir``."""
    return Path(flash_dir) / mission_document(sysid)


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


TMP_SUFFIX = ".tmp"


def temp_prefix(path: Path) -> str:
    """The name prefix of ``path``'s temporary files (``.<name>.``)."""
    return f".{path.name}."


def stale_temp_files(path: Path) -> list[Path]:
    """Temporary files of interrupted writes of ``path`` (none of another document)."""
    prefix = temp_prefix(path)
    try:
        entries = list(os.scandir(path.parent))
    except FileNotFoundError:
        return []
    return sorted(
        path.parent / e.name
        for e in entries
        if e.name.startswith(prefix) and e.name.endswith(TMP_SUFFIX) and e.is_file()
    )


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file, fsync, replace, fsync dir)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=temp_prefix(path), suffix=TMP_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
    _fsync_dir(path.parent)


def atomic_write_json(path: Path, data: object) -> None:
    """``data`` as indented JSON (strict: no NaN), written with :func:`atomic_write`."""
    text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False) + "\n"
    atomic_write(path, text.encode())


class FileFlash:
    """A directory of flash documents (``firmware_model.fc.flash.Flash``)."""

    def __init__(self, directory: Path | str) -> None:
        self.directory = Path(directory)

    def path(self, name: str) -> Path:
        return self.directory / name

    def read(self, name: str) -> bytes | None:
        try:
            return self.path(name).read_bytes()
        except FileNotFoundError:
            return None

    def write(self, name: str, data: bytes) -> None:
        atomic_write(self.path(name), data)

    def move_aside(self, name: str, why: str) -> None:
        path = self.path(name)
        target = path.with_name(path.name + ".corrupt")
        log.warning("flash file %s is corrupt (%s); moved to %s, using defaults", path, why, target)
        try:
            os.replace(path, target)
        except OSError as exc:
            log.error("cannot move corrupt flash file %s aside: %s", path, exc)

    def describe(self, name: str) -> str:
        return str(self.path(name))

    def remove_stale(self, name: str) -> int:
        removed = 0
        for leftover in stale_temp_files(self.path(name)):
            with contextlib.suppress(FileNotFoundError):
                leftover.unlink()
                removed += 1
        return removed


def store_params(flash_dir: Path | str, sysid: int, values: Mapping[str, float]) -> None:
    """Store ``values`` as vehicle ``sysid``'s parameters in ``flash_dir`` (what an earlier
    session would have left there); the rest keep their defaults."""
    ParamFlash(FileFlash(flash_dir), sysid, all_params()).save(values)


def provision_signing(
    flash_dir: Path | str, sysids: range, key: SigningKey | None, timestamp: int
) -> list[str]:
    """Put the signing key into each FC's flash before it boots, as one would flash an SD
    card: an FC without a key gets ``key``; one with another key keeps it (the message says
    so); ``key`` None turns signing off on every FC (``--unsigned``). The messages to show."""
    flash = FileFlash(flash_dir)
    notes = []
    for sysid in sysids:
        store = SigningFlash(flash, sysid)
        record = store.load()
        if key is None:
            if record.key is not None or record.corrupt:
                store.save(None, record.timestamp)
                notes.append(f"FC {sysid}: signing key {record.key!r} removed (--unsigned)")
        elif record.key is None:
            store.save(key, max(timestamp, record.timestamp))
        elif record.key != key:
            notes.append(
                f"FC {sysid} keeps its stored signing key {record.key.key_id_hex}, not "
                f"{key.key_id_hex}: `formation keys install` changes it (signed with the old "
                "key), --unsigned once removes it"
            )
    return notes
