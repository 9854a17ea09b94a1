"""``formation cmd arm|disarm|takeoff|start|hold|rtl|land|mode|reboot``: commands to the
fleet."""

from __future__ import annotations

import argparse
import sys

from formation_cli.operator_common import (
    EXIT_BAD_INPUT,
    connection_parent,
    report,
    run_async,
    selected,
    with_operator,
)

EPILOG = (
    "Each command goes to every selected vehicle at once (COMMAND_LONG, acknowledged, "
    "retried); take-off and landing are followed to their end unless --no-wait. Exit codes: "
    "0 every vehicle accepted, 1 some vehicle refused or did not answer, 2 bad input. "
    "See docs/operator.md."
)
ACTIONS = {
    "arm": "arm the motors (the estimator must be healthy)",
    "disarm": "disarm (on the ground; --force in the air)",
    "takeoff": "take off to --altitude (default: the vehicle's TKO_ALT) and hold",
    "start": "start the formation mission (MISSION_START; takes off first if armed)",
    "hold": "hover in place (mode HOLD; hold every vehicle, or move a single one away)",
    "rtl": "return to launch: back over home at the current altitude, land, disarm",
    "land": "land where the vehicle is, then disarm",
    "mode": "switch to a mode (HOLD, TAKEOFF, MISSION, RTL, LAND, FORMATION)",
    "reboot": "reboot the flight controller (disarmed only)",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "cmd",
        help="send commands: arm, disarm, takeoff, start, hold, rtl, land, mode, reboot",
        description="MAVLink commands to one vehicle or the fleet, with per-vehicle results.",
        epilog=EPILOG,
    )
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name, text in ACTIONS.items():
        a = actions.add_parser(name, parents=[connection_parent("all")], help=text, epilog=EPILOG)
        if name in ("disarm",):
            a.add_argument("--force", action="store_true", help="disarm even in the air")
        if name == "takeoff":
            a.add_argument("--altitude", type=float, metavar="M", help="altitude above origin, m")
        if name in ("takeoff", "land"):
            a.add_argument("--no-wait", action="store_true", help="return once it is running")
        if name == "mode":
            a.add_argument("mode", metavar="MODE", help="mode name or number")
        a.set_defaults(func=run)


def _command(args: argparse.Namespace):
    from gcs.operator import command_client as cc

    if args.action == "arm":
        return cc.arm()
    if args.action == "disarm":
        return cc.disarm(args.force)
    if args.action == "takeoff":
        return cc.takeoff(args.altitude)
    if args.action == "start":
        return cc.start_formation()
    if args.action == "hold":
        return cc.hold()
    if args.action == "rtl":
        return cc.return_to_launch()
    if args.action == "land":
        return cc.land()
    if args.action == "mode":
        return cc.set_mode(args.mode)
    return cc.reboot()


def run(args: argparse.Namespace) -> int:
    try:
        sysids = selected(args)
        cmd = _command(args)
    except ValueError as exc:
        print(f"formation cmd: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    wait = not getattr(args, "no_wait", False)
    if not args.quiet and wait and args.action in ("takeoff", "land"):
        print(f"{cmd.label}: waiting for vehicles {sysids} to finish", file=sys.stderr)

    async def body(op) -> int:
        return report(await op.command(cmd, sysids, wait=wait), f"cmd {cmd.label}")

    return run_async(with_operator(args, body))
