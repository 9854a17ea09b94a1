"""``formation log replay FILE``: rebuild the vehicle states recorded in a .tlog."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from formation_cli.arg_types import TIME_S


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "log",
        help="telemetry logs (.tlog): replay into the GCS's vehicle state",
        description="Telemetry logs written by the operator commands (--tlog) and by "
        "formation gcs --tlog: 8-byte big-endian microsecond timestamp + raw MAVLink packet, "
        "as pymavlink's mavlogdump reads them.",
    )
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    replay = actions.add_parser(
        "replay",
        help="feed a .tlog into a vehicle registry and print the vehicle states",
        description="Every packet of FILE goes through the GCS's VehicleRegistry as if it "
        "had just arrived; the states at the end (or at --until) are printed. Exit codes: "
        "0 ok, 2 unreadable file.",
    )
    replay.add_argument("file", type=Path, metavar="FILE", help="the .tlog to replay")
    replay.add_argument("--until", type=TIME_S, metavar="S", help="stop S seconds into the log")
    replay.add_argument("--json", action="store_true", help="print the states as JSON")
    replay.set_defaults(func=run_replay)


def _row(v: dict) -> str:
    pos = v.get("position_world_m")
    where = "-" if pos is None else "(" + ", ".join(f"{c:.2f}" for c in pos) + ") m"
    armed = "armed" if v["armed"] else "disarmed"
    return (
        f"vehicle {v['sysid']}/{v['compid']}: {v['mode']:<9} {armed:<8} position {where}, "
        f"{v['heartbeats']} heartbeats, {v['messages']} messages, {v['seq_lost']} lost"
    )


def run_replay(args: argparse.Namespace) -> int:
    from gcs.operator.tlog import replay_tlog

    try:
        result = replay_tlog(args.file, until_s=args.until)
    except (OSError, ValueError) as exc:
        print(f"formation log: error: {exc}", file=sys.stderr)
        return 2
    states = result.registry.summary(result.now_s)
    if args.json:
        print(
            json.dumps(
                {
                    "file": str(args.file),
                    "packets": result.packets,
                    "duration_s": result.duration_s,
                    "vehicles": states,
                },
                indent=2,
                default=float,
            )
        )
        return 0
    print(
        f"{args.file}: {result.packets} packets over {result.duration_s:.2f} s, "
        f"{len(states)} vehicles"
    )
    for v in states:
        print(_row(v))
    return 0
