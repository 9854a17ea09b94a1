"""Shared options and plumbing of the operator commands (mission, param, cmd).

Exit codes: 0 every selected vehicle succeeded, 1 at least one failed (no answer, refused,
verification failed), 2 bad input (arguments, files: nothing is sent), 130 interrupted.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, TextIO, TypeVar

from formation_cli.arg_types import MAX_SYSID, PORT, PORT_OR_OFF, SYSID, integer
from formation_cli.ports import port_help, resolve
from formation_cli.signing_args import add_signing_args, resolve_key

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
T = TypeVar("T")


def _address(text: str) -> tuple[int, tuple[str, int]]:
    sysid, sep, rest = text.partition("=")
    host, colon, port = rest.rpartition(":")
    if not (sep and colon and host):
        raise argparse.ArgumentTypeError(f"wants SYSID=HOST:PORT, got {text!r}")
    return SYSID(sysid), (host, PORT(port))


def _bind(text: str) -> tuple[str, int]:
    host, colon, port = text.rpartition(":")
    if not colon:
        return text, 0
    return host or "0.0.0.0", PORT_OR_OFF(port)


def connection_parent(vehicle_default: str | None = "all") -> argparse.ArgumentParser:
    """Options every operator subcommand takes (as an argparse parent)."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("vehicles and connection")
    g.add_argument(
        "--vehicle",
        "-V",
        default=vehicle_default,
        required=vehicle_default is None,
        metavar="SEL",
        help="all, a system id (2), a list (2,3) or a range (1-3)"
        + (f"; default {vehicle_default}" if vehicle_default else ""),
    )
    g.add_argument("--api-host", default="127.0.0.1", help="host of the API ports (127.0.0.1)")
    g.add_argument(
        "--api-base",
        type=PORT,
        help=port_help("FORMATION_API_BASE", "API port of vehicle 1; vehicle k at +k-1"),
    )
    g.add_argument(
        "--count",
        type=integer(1, MAX_SYSID),
        default=5,
        help=f"vehicles 1..COUNT in the map, COUNT <= {MAX_SYSID} (5)",
    )
    g.add_argument(
        "--address",
        dest="addresses",
        type=_address,
        action="append",
        metavar="SYSID=HOST:PORT",
        help="explicit address of a vehicle, repeatable (e.g. a real ESP32 bridge); "
        "with any --address only the listed vehicles are known",
    )
    g.add_argument("--bind", type=_bind, metavar="HOST[:PORT]", help="local socket (ephemeral)")
    g.add_argument("--tlog", type=Path, metavar="FILE", help="record every packet to this .tlog")
    g.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    add_signing_args(p)
    return p


def api_base(args: argparse.Namespace) -> int:
    """``--api-base``, else $FORMATION_API_BASE, else 14540."""
    return resolve(args.api_base, "FORMATION_API_BASE")


def vehicle_map(args: argparse.Namespace) -> dict[int, tuple[str, int]] | None:
    if args.addresses:
        return dict(args.addresses)
    return None


async def with_operator(args: argparse.Namespace, body: Callable[[Any], Awaitable[T]]) -> T:
    """Connect as the arguments say, run ``body(operator)``, close."""
    from gcs.operator import Operator
    from gcs.operator.mission_limits import MISSION_CAPACITY

    op = await Operator.connect(
        vehicle_map(args),
        api_host=args.api_host,
        api_base=api_base(args),
        count=args.count,
        bind=args.bind,
        tlog_path=args.tlog,
        mission_capacity=getattr(args, "capacity", None) or MISSION_CAPACITY,
        signing_key=resolve_key(args),
    )
    try:
        return await body(op)
    finally:
        await op.close()


def run_async(coro: Awaitable[int]) -> int:
    """Run the command's coroutine; Ctrl-C is exit code 130."""
    try:
        return asyncio.run(coro)  # type: ignore[arg-type]
    except KeyboardInterrupt:
        return 130


def selected(args: argparse.Namespace) -> list[int]:
    """The --vehicle selection against the address map (ValueError if bad)."""
    from gcs.operator.connection import default_vehicles
    from gcs.operator.selection import resolve_vehicles

    table = vehicle_map(args) or default_vehicles(args.api_host, api_base(args), args.count)
    return resolve_vehicles(args.vehicle, table)


def report(results: dict[int, Any], what: str, out: TextIO = sys.stdout) -> int:
    """One line per vehicle (``ok``/``FAILED`` and the detail); the exit code."""
    failed = 0
    for sysid, r in sorted(results.items()):
        failed += not r.ok
        print(f"vehicle {sysid}: {'ok' if r.ok else 'FAILED'}: {r.detail}", file=out)
    if len(results) > 1:
        print(f"{what}: {len(results) - failed}/{len(results)} vehicles ok", file=out)
    return EXIT_OK if not failed else EXIT_FAILED


class FleetProgress:
    """Progress of a fleet transfer on stderr: one updating line on a terminal, else a
    line per vehicle at 25 % steps and at the end."""

    def __init__(
        self, sysids: list[int], label: str, quiet: bool = False, out: TextIO = sys.stderr
    ):
        self.label = label
        self.quiet = quiet
        self.out = out
        self.tty = out.isatty()
        self.done = {k: 0 for k in sysids}
        self.total = {k: 0 for k in sysids}
        self._quarter = {k: -1 for k in sysids}
        self._last_draw = 0.0
        self._t0 = time.monotonic()

    def __call__(self, sysid: int, done: int, total: int) -> None:
        self.done[sysid], self.total[sysid] = done, total
        if self.quiet:
            return
        if self.tty:
            now = time.monotonic()
            if now - self._last_draw >= 0.1 or done == total:
                self._last_draw = now
                parts = " ".join(f"{k}:{self.done[k]}/{self.total[k] or '?'}" for k in self.done)
                print(f"\r{self.label} {parts}", end="", file=self.out, flush=True)
            return
        quarter = 4 if total == 0 else done * 4 // total
        if quarter > self._quarter[sysid]:
            self._quarter[sysid] = quarter
            elapsed = time.monotonic() - self._t0
            print(
                f"{self.label}: vehicle {sysid} {done}/{total} ({elapsed:.1f} s)",
                file=self.out,
                flush=True,
            )

    def finish(self) -> None:
        if self.tty and not self.quiet:
            print(file=self.out, flush=True)
