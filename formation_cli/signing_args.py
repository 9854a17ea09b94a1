"""The signing options of the commands, the user's key file, and which key a command uses.

Every command that speaks MAVLink (``sitl``, ``gcs``, ``demo``, ``param``, ``cmd``,
``mission``, ``keys install``) takes ``--signing-key FILE``, ``--signing-passphrase TEXT``
and ``--unsigned``. The key is, in this order (docs/protocol.md, section "Signing"):

1. none with ``--unsigned``;
2. the file ``--signing-key FILE`` (one line of 64 hex digits);
3. ``sha256(TEXT)`` for ``--signing-passphrase TEXT`` (as MAVProxy and QGroundControl
   compute it; a command line is visible to other users in ``ps``, so prefer a file);
4. the file named by ``$FORMATION_SIGNING_KEY``;
5. the user's key, ``${XDG_CONFIG_HOME:-~/.config}/formation-sitl/signing.key``, if it
   exists. ``formation demo`` and ``formation sitl`` with a scenario that is signed by
   default (the lab) create it on first use; other commands then send unsigned.

Key files are written through a temporary file (mode 0600, directory 0700), fsynced and
renamed into place: a crash leaves the old file or the new one.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import secrets
import stat
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # (the CLI imports firmware_model only when a command runs)
    from firmware_model.mavlink.signing import SigningKey

KEY_ENV = "FORMATION_SIGNING_KEY"
CONFIG_DIR_NAME = "formation-sitl"
KEY_FILE_NAME = "signing.key"


def add_signing_args(parser: argparse.ArgumentParser, default_note: str = "") -> None:
    """The three signing options, in their own group."""
    g = parser.add_argument_group("MAVLink 2 signing (docs/protocol.md, section Signing)")
    g.add_argument(
        "--signing-key",
        type=Path,
        metavar="FILE",
        help=f"sign with the key in FILE (64 hex digits; default ${KEY_ENV}, else the "
        f"user's key {user_key_path()} if it exists{default_note})",
    )
    g.add_argument(
        "--signing-passphrase",
        metavar="TEXT",
        help="sign with sha256(TEXT), MAVProxy's and QGroundControl's key for a passphrase",
    )
    g.add_argument("--unsigned", action="store_true", help="no signing (opt out)")


def config_dir() -> Path:
    """``${XDG_CONFIG_HOME:-~/.config}/formation-sitl``."""
    base = os.environ.get("XDG_CONFIG_HOME") or ""
    root = Path(base) if os.path.isabs(base) else Path.home() / ".config"
    return root / CONFIG_DIR_NAME


def user_key_path() -> Path:
    return config_dir() / KEY_FILE_NAME


def read_key_file(path: Path) -> SigningKey:
    """The key in ``path`` (ValueError naming the file and what is wrong)."""
    from firmware_model.mavlink.signing import BadKeyError, SigningKey

    try:
        text = Path(path).read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"signing key {path}: cannot read: {exc}") from None
    lines = [line for line in text.splitlines() if line.strip()]
    if len(lines) != 1:
        raise ValueError(f"signing key {path}: wants one line of 64 hex digits")
    try:
        return SigningKey.from_hex(lines[0])
    except BadKeyError as exc:
        raise ValueError(f"signing key {path}, line 1: {exc}") from None


def write_key_file(path: Path, key: SigningKey, *, force: bool = False) -> None:
    """Write ``key`` to ``path`` (0600) atomically; FileExistsError unless ``force``."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"signing key {path} exists (use --force to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="ascii") as handle:  # (mkstemp: mode 0600)
            handle.write(key.hex() + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def readable_by_others(path: Path) -> bool:
    """The file's mode lets group or others read it."""
    return bool(Path(path).stat().st_mode & (stat.S_IRGRP | stat.S_IROTH))


def resolve_key(
    args: argparse.Namespace, *, create_default: bool = False, user_default: bool = True
) -> SigningKey | None:
    """The key the command signs with (see the module docstring); None: unsigned.

    ``create_default``: make the user's key if there is none yet (and say so on stderr);
    ``user_default`` False: only an explicit key (option or environment) counts.
    ValueError for a key file or passphrase that is not usable.
    """
    from firmware_model.mavlink.signing import BadKeyError, SigningKey

    if getattr(args, "unsigned", False):
        return None
    path = getattr(args, "signing_key", None)
    passphrase = getattr(args, "signing_passphrase", None)
    if path is not None and passphrase is not None:
        raise ValueError("give --signing-key or --signing-passphrase, not both")
    if path is not None:
        return read_key_file(path)
    if passphrase is not None:
        try:
            return SigningKey.from_passphrase(passphrase)
        except BadKeyError as exc:
            raise ValueError(str(exc)) from None
    env = os.environ.get(KEY_ENV)
    if env:
        return read_key_file(Path(env))
    if not user_default:
        return None
    default = user_key_path()
    if default.exists():
        return read_key_file(default)
    if not create_default:
        return None
    key = SigningKey(secrets.token_bytes(32))
    try:
        write_key_file(default, key)
    except FileExistsError:  # another process made it just now
        return read_key_file(default)
    print(f"signing: created the lab key {key.key_id_hex} in {default}", file=sys.stderr)
    return key


def explicit(args: argparse.Namespace) -> bool:
    """A signing option (or $FORMATION_SIGNING_KEY) was given."""
    return bool(
        getattr(args, "unsigned", False)
        or getattr(args, "signing_key", None) is not None
        or getattr(args, "signing_passphrase", None) is not None
        or os.environ.get(KEY_ENV)
    )


def describe(key: SigningKey | None) -> str:
    """For the ready lines: ``signed (key 1a2b3c4d)`` or ``unsigned``."""
    return f"signed (key {key.key_id_hex})" if key is not None else "unsigned"
