"""``formation keys``: create, show, install and remove MAVLink 2 signing keys.

* ``create [--out FILE] [--force] [--passphrase-stdin]``: a random key (or sha256 of a
  passphrase read from stdin, never from the command line) in FILE, by default the user's
  key ``${XDG_CONFIG_HOME:-~/.config}/formation-sitl/signing.key``.
* ``show [--signing-key FILE]``: the key's id and file (never the key).
* ``install [--new-key FILE] [--make-default]``: SETUP_SIGNING to each selected vehicle,
  signed with the current key (the usual signing options), confirmed under the new key
  (gcs.operator.key_install). ``--new-key`` defaults to the user's key;
  ``--make-default`` then copies it there once every vehicle took it.
* ``remove``: the zero key (signing off), signed with the current key.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from formation_cli.operator_common import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_OK,
    connection_parent,
    selected,
    vehicle_map,
)
from formation_cli.signing_args import (
    add_signing_args,
    read_key_file,
    readable_by_others,
    resolve_key,
    user_key_path,
    write_key_file,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "keys",
        help="MAVLink 2 signing keys: create, show, install on vehicles, remove",
        description="Create, show, install and remove MAVLink 2 signing keys "
        "(docs/protocol.md, section Signing).",
    )
    ks = p.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    c = ks.add_parser("create", help="a new key file (random, or from a passphrase)")
    c.add_argument("--out", type=Path, help=f"key file to write (default {user_key_path()})")
    c.add_argument("--force", action="store_true", help="replace an existing file")
    c.add_argument(
        "--passphrase-stdin",
        action="store_true",
        help="the key is sha256 of the first line of stdin (MAVProxy's and QGC's key)",
    )
    c.set_defaults(func=run_create)
    s = ks.add_parser("show", help="the id and file of the key the commands use")
    add_signing_args(s)
    s.set_defaults(func=run_show)
    parent = connection_parent()
    i = ks.add_parser("install", parents=[parent], help="SETUP_SIGNING: give vehicles a (new) key")
    i.add_argument("--new-key", type=Path, metavar="FILE", help="the key to install (user's)")
    i.add_argument(
        "--make-default",
        action="store_true",
        help="copy the new key to the user's key file once every vehicle has it",
    )
    i.set_defaults(func=run_install)
    r = ks.add_parser("remove", parents=[parent], help="turn signing off on vehicles")
    r.set_defaults(func=run_remove)


def run_create(args: argparse.Namespace) -> int:
    from firmware_model.mavlink.signing import BadKeyError, SigningKey

    out = args.out or user_key_path()
    if args.passphrase_stdin:
        line = sys.stdin.readline().rstrip("\r\n")
        try:
            key = SigningKey.from_passphrase(line)
        except BadKeyError as exc:
            raise ValueError(f"stdin: {exc}") from None
    else:
        import secrets

        key = SigningKey(secrets.token_bytes(32))
    write_key_file(out, key, force=args.force)
    print(f"key {key.key_id_hex} written to {out}")
    return EXIT_OK


def run_show(args: argparse.Namespace) -> int:
    key = resolve_key(args)
    if key is None:
        print(f"no key (none given, and no {user_key_path()}): commands send unsigned")
        return EXIT_FAILED
    print(f"key {key.key_id_hex}" + (f" from {args.signing_key}" if args.signing_key else ""))
    path = args.signing_key or user_key_path()
    if Path(path).exists() and readable_by_others(path):
        print(f"warning: {path} is readable by other users (chmod 600 it)", file=sys.stderr)
    return EXIT_OK


def _install(args: argparse.Namespace, new_key) -> int:
    from formation_cli.operator_common import api_base
    from gcs.operator.connection import default_vehicles
    from gcs.operator.key_install import install_key

    current = resolve_key(args)
    table = vehicle_map(args) or default_vehicles(args.api_host, api_base(args), args.count)
    chosen = selected(args)
    bind = args.bind or ("127.0.0.1", 0)
    results = install_key({k: table[k] for k in chosen}, new_key, current, bind=bind)
    failed = 0
    for sysid, result in sorted(results.items()):
        failed += not result.ok
        print(f"vehicle {sysid}: {'ok' if result.ok else 'FAILED'}: {result.detail}")
    return EXIT_FAILED if failed else EXIT_OK


def run_install(args: argparse.Namespace) -> int:
    path = args.new_key or user_key_path()
    if not Path(path).exists():
        print(
            f"formation keys install: no key {path}: run `formation keys create`", file=sys.stderr
        )
        return EXIT_BAD_INPUT
    new_key = read_key_file(path)
    code = _install(args, new_key)
    if code == EXIT_OK and args.make_default and args.new_key is not None:
        write_key_file(user_key_path(), new_key, force=True)
        print(f"key {new_key.key_id_hex} is now the user's key ({user_key_path()})")
    return code


def run_remove(args: argparse.Namespace) -> int:
    return _install(args, None)
