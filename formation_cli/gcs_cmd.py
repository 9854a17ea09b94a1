"""``formation gcs``: the ground station (Vicon fusion, ellipse fit, 20 Hz uplink)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from formation_cli.arg_types import DURATION_S, PORT, PORT_OR_OFF
from formation_cli.ports import port_help, resolve
from formation_cli.signing_args import add_signing_args, describe, resolve_key

MAX_CONFIG_BYTES = 1_000_000


def _body(text: str) -> tuple[str, int]:
    name, sep, sysid = text.partition("=")
    if not sep or not name or not sysid.strip().isdigit():
        raise argparse.ArgumentTypeError(f"--body wants NAME=SYSID, got {text!r}")
    return name, int(sysid)


def _mission(text: str) -> dict[str, float] | bool:
    if text.lower() == "none":
        return False
    parts = text.split(",")
    if len(parts) not in (5, 6):
        raise argparse.ArgumentTypeError(
            f"--mission wants CX,CY,A,B,ROT[,Z] (m, m, m, m, rad, m) or none, got {text!r}"
        )
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--mission: not numbers: {text!r}") from None
    keys = ["center_x_m", "center_y_m", "semi_major_m", "semi_minor_m", "rotation_rad"]
    return dict(zip([*keys, "center_z_m"], values, strict=False))


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "gcs",
        help="run the ground station: Vicon fusion, ellipse fit, 20 Hz uplink to the FCs",
        description=(
            "Receive the Vicon Tracker UDP Object Stream and the vehicles' MAVLink telemetry, "
            "fit the leader's ellipse and send FORMATION_ELLIPSE (20 Hz) and each vehicle's "
            "VISION_POSITION_ESTIMATE to it, timed on the mocap frame clock. Stops on "
            "SIGINT/SIGTERM or after --duration."
        ),
    )
    p.add_argument("--host", default=None, help="MAVLink bind address (127.0.0.1)")
    p.add_argument(
        "--port", type=PORT, default=None, help=port_help("FORMATION_GCS_PORT", "MAVLink UDP port")
    )
    p.add_argument("--vicon-host", default=None, help="Vicon bind address (127.0.0.1)")
    p.add_argument(
        "--vicon-port",
        type=PORT,
        default=None,
        help=port_help("FORMATION_VICON_PORT", "Vicon UDP port"),
    )
    p.add_argument("--pose-rate", type=float, default=None, help="pose forwarding Hz (40, 0 off)")
    p.add_argument("--ellipse-rate", type=float, default=None, help="ellipse uplink Hz (20)")
    p.add_argument(
        "--body",
        dest="bodies",
        type=_body,
        action="append",
        metavar="NAME=SYSID",
        help="Vicon body -> system id, repeatable (default fc1=1 .. fc5=5)",
    )
    p.add_argument("--leader", type=int, default=None, help="leader system id (1)")
    p.add_argument(
        "--mission",
        type=_mission,
        default=None,
        metavar="CX,CY,A,B,ROT[,Z]",
        help="mission ellipse published until a fit is good (0,0,3,2,0,1.5), or none",
    )
    p.add_argument(
        "--fit-any-mode",
        action="store_true",
        help="feed the fit in every leader mode (default: only in MISSION and FORMATION)",
    )
    p.add_argument(
        "--leader-gets-fit",
        action="store_true",
        help="send the leader the fit too (default: the leader gets the mission ellipse)",
    )
    p.add_argument("--config", type=Path, help="TOML file with GcsConfig keys (CLI wins)")
    p.add_argument(
        "--view-port",
        type=PORT_OR_OFF,
        default=None,
        help="serve the live 3D web view on this port (0: any free one; default: no view)",
    )
    p.add_argument("--view-host", default="127.0.0.1", help="web view address (127.0.0.1)")
    p.add_argument(
        "--allow-remote-view",
        action="store_true",
        help="let --view-host be beyond loopback (the view is then reachable from the network)",
    )
    p.add_argument(
        "--api-base",
        type=PORT,
        help=port_help("FORMATION_API_BASE", "the vehicles' API ports for the view's controls"),
    )
    p.add_argument("--tlog", type=Path, metavar="FILE", help="record every MAVLink packet here")
    p.add_argument("--duration", type=DURATION_S, help="stop after this many wall seconds")
    p.add_argument("--status-json", type=Path, help="write the status here on exit")
    add_signing_args(p)
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    p.set_defaults(func=run)


def _config_table(args: argparse.Namespace) -> dict[str, Any]:
    table: dict[str, Any] = {}
    if args.config is not None:
        from firmware_model.config import ConfigError, parse_toml

        with open(args.config, "rb") as handle:
            raw = handle.read(MAX_CONFIG_BYTES + 1)
        if len(raw) > MAX_CONFIG_BYTES:
            raise ValueError(f"{args.config}: larger than {MAX_CONFIG_BYTES} bytes")
        try:
            table = dict(parse_toml(raw.decode("utf-8"), str(args.config)))
        except UnicodeDecodeError as exc:
            raise ValueError(f"{args.config}: not a TOML configuration: {exc}") from None
        except ConfigError as exc:
            raise ValueError(f"{args.config}: not a TOML configuration: {exc.problem}") from None
    if args.bodies:
        table["bodies"] = dict(args.bodies)
    if args.mission is not None:
        table["mission"] = args.mission
    if args.fit_any_mode:
        table["fit_leader_modes"] = "any"
    if args.leader_gets_fit:
        table["leader_flies_mission"] = False
    return table


def _port(given: int | None, table: dict[str, Any], key: str, variable: str) -> int | None:
    """The option if given, else the config file's key (None: let the table set it), else
    the environment variable or the default."""
    if given is not None or key in table:
        return given
    return resolve(None, variable)


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=False))
    os.replace(tmp, path)


def run(args: argparse.Namespace) -> int:
    from gcs.app import GcsConfig, GroundStation

    if args.view_port is not None:  # before anything binds
        from gcs.web.access import check_view_host

        check_view_host(args.view_host, args.allow_remote_view)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    table = _config_table(args)
    config = GcsConfig.from_mapping(
        table,
        host=args.host,
        port=_port(args.port, table, "port", "FORMATION_GCS_PORT"),
        vicon_host=args.vicon_host,
        vicon_port=_port(args.vicon_port, table, "vicon_port", "FORMATION_VICON_PORT"),
        pose_rate_hz=args.pose_rate,
        ellipse_rate_hz=args.ellipse_rate,
        leader_sysid=args.leader,
        tlog_path=args.tlog,
    )
    key = resolve_key(args)
    config = dataclasses.replace(config, signing_key=key)
    gcs = GroundStation(config)
    stop = threading.Event()

    def handler(signum: int, _frame: object) -> None:
        logging.getLogger(__name__).info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    bodies = " ".join(f"{n}={s}" for n, s in config.bodies.items())
    mission = "none" if config.mission is None else "mission ellipse until a fit"
    if config.leader_flies_mission and config.mission is not None:
        mission += f" (always for the leader {config.leader_sysid})"
    print(
        f"GCS ready: MAVLink {config.host}:{config.port}, Vicon {config.vicon_host}:"
        f"{config.vicon_port}, bodies {bodies}, leader {config.leader_sysid}, ellipse "
        f"{config.ellipse_rate_hz:g} Hz, poses {config.pose_rate_hz:g} Hz, {mission}, "
        f"{describe(key)}",
        flush=True,
    )
    view = _start_view(args, gcs, config) if args.view_port is not None else None
    try:
        gcs.run(stop, args.duration)
    finally:
        if view is not None:
            view.close()  # a GcsViewSession
        gcs.close()
        status = gcs.status()
        if args.status_json is not None:
            _write_json(args.status_json, status)
    ellipse = status["ellipse"]
    print(
        f"GCS stopped: {len(status['vehicles'])} vehicles, {ellipse['cycles']} ellipse cycles "
        f"({ellipse['flags']}), clock {status['clock']['source']} at "
        f"{status['clock']['gcs_time_s']:.2f} s",
        file=sys.stderr,
        flush=True,
    )
    return 0


def _start_view(args: argparse.Namespace, gcs, config):
    """The web view of this GCS (gcs/web), with operator controls on the API ports."""
    from gcs.web.session import GcsViewSession

    session = GcsViewSession.start(
        gcs,
        host=args.view_host,
        port=args.view_port,
        allow_remote=args.allow_remote_view,
        api_base=resolve(args.api_base, "FORMATION_API_BASE"),
        signing_key=config.signing_key,
    )
    print(f"web view: {session.view.url}", flush=True)  # with the operator token
    return session


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m formation_cli.gcs_cmd``) until the launcher has it."""
    parser = argparse.ArgumentParser(prog="formation")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = parser.parse_args(["gcs", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args))
    except (ValueError, OSError) as exc:
        print(f"formation gcs: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
