"""``formation sitl``: run the world and the emulated flight controllers over UDP."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from formation_cli.arg_types import (
    DURATION_S,
    MAX_SYSID,
    PORT,
    PORT_OR_OFF,
    SEED,
    SPEED,
    TIME_S,
    integer,
)
from formation_cli.ports import port_help, resolve
from formation_cli.signing_args import add_signing_args, describe, explicit, resolve_key

if TYPE_CHECKING:
    from firmware_model.mavlink.signing import SigningKey
    from sitl.runtime.loop import SitlConfig

MAX_VEHICLES = MAX_SYSID // 5 * 5
"""250: whole groups of five, every system id below the ground station's 255."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sitl",
        help="run the SITL: world + flight controllers speaking MAVLink 2 over UDP",
        description=(
            "Run the world and N emulated flight controllers. Vehicle s (1-based) listens on "
            "API port API_BASE+s-1 and sends telemetry to the GCS at GCS_HOST:GCS_PORT from "
            "port LOCAL_BASE+s-1. Stops on SIGINT/SIGTERM or after --duration."
        ),
    )
    p.add_argument("--scenario", default="lab", help="scenario name or TOML path (lab)")
    p.add_argument("--speed", type=SPEED, default=1.0, help="simulated/wall time factor (1)")
    p.add_argument(
        "--vehicles",
        type=vehicle_count,
        default=5,
        help=f"number of FCs: groups of one leader and four followers, a multiple of 5 in "
        f"5-{MAX_VEHICLES} (5)",
    )
    p.add_argument(
        "--workers",
        type=integer(1, MAX_VEHICLES // 5),
        default=1,
        help="processes sharing the groups, one Wi-Fi cell each (docs/sitl.md); "
        "more than 1 needs --vicon-port 0 (1)",
    )
    p.add_argument(
        "--seed", type=SEED, default=0, help="seed of every random stream: wind, sensors, links (0)"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario value, repeatable (e.g. --set control.FORM_K1=1.0)",
    )
    p.add_argument("--host", default="127.0.0.1", help="address the FC sockets bind to (127.0.0.1)")
    p.add_argument("--gcs-host", default="127.0.0.1", help="where the telemetry goes (127.0.0.1)")
    p.add_argument(
        "--gcs-port",
        type=PORT,
        help=port_help("FORMATION_GCS_PORT", "UDP port of the ground station's telemetry link"),
    )
    p.add_argument(
        "--api-base",
        type=PORT,
        help=port_help("FORMATION_API_BASE", "API port of vehicle 1; vehicle s at API_BASE+s-1"),
    )
    p.add_argument(
        "--local-base",
        type=PORT,
        help=port_help(
            "FORMATION_LOCAL_BASE", "source port of vehicle 1's telemetry; vehicle s at +s-1"
        ),
    )
    p.add_argument(
        "--vision",
        choices=("internal", "mavlink"),
        default="internal",
        help="internal: the SITL feeds mocap fixes to each FC; mavlink: only from the GCS "
        "(internal)",
    )
    p.add_argument(
        "--vicon-host", default="127.0.0.1", help="where the Vicon stream goes (127.0.0.1)"
    )
    p.add_argument(
        "--vicon-port",
        type=PORT_OR_OFF,
        help=port_help(
            "FORMATION_VICON_PORT",
            "UDP port of the emulated Vicon Tracker's Object Stream (120 Hz); 0: off",
        ),
    )
    p.add_argument(
        "--vicon-source-port",
        type=PORT_OR_OFF,
        default=0,
        help="local port the Vicon stream is sent from (0: any free one)",
    )
    p.add_argument(
        "--control-port",
        type=PORT,
        default=None,
        help="UDP port of the SITL control channel (JSON: wind, links, cameras; "
        "docs/web_view.md); default off",
    )
    p.add_argument(
        "--flash-dir",
        type=Path,
        default=Path(".sitl-flash"),
        help="directory of the FCs' parameter flash files, kept between runs (.sitl-flash)",
    )
    p.add_argument(
        "--duration", type=DURATION_S, help="stop after this much simulated time [s] (> 0)"
    )
    p.add_argument("--metrics-json", type=Path, help="write truth metrics here on exit")
    p.add_argument(
        "--truth-metrics",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="sample the truth metrics at 100 Hz (default: with --metrics-json); "
        "--no-truth-metrics leaves only the loop's counters in the report",
    )
    p.add_argument(
        "--start-at",
        type=TIME_S,
        metavar="T",
        help="arm and start the mission on every FC at simulated time T (reproducible runs)",
    )
    p.add_argument(
        "--links",
        metavar="PROFILE",
        help=(
            "link profile of every vehicle's ESP32 bridge (ideal, esp32, esp32-powersave, "
            "degraded or a .toml path; sets links.profile, default: the scenario's), or none: "
            "no link emulation (zero-latency pass-through)"
        ),
    )
    p.add_argument(
        "--api-bypass",
        action="store_true",
        help="API-port traffic skips the emulated links (the GCS link still crosses them)",
    )
    p.add_argument(
        "--metrics-from",
        type=TIME_S,
        metavar="T",
        help="also report truth metrics accumulated from simulated time T (e.g. a recovery)",
    )
    add_signing_args(
        p,
        "; with a scenario signed by default (lab) the user's key is created on first use. "
        "The key goes into the flash of every FC that has none",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    p.set_defaults(func=run)


_WHOLE_FORMATIONS = (
    f"the SITL flies whole formations of one leader and four followers, so the count must be "
    f"a multiple of 5 in 5-{MAX_VEHICLES} (e.g. 5, 10, 100)"
)
_VEHICLES_RANGE = integer(5, MAX_VEHICLES)


def vehicle_count(text: str) -> int:
    """``--vehicles``: a multiple of 5 (whole formations) in 5..MAX_VEHICLES."""
    try:
        value = _VEHICLES_RANGE(text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{exc}: {_WHOLE_FORMATIONS}") from None
    if value % 5:
        raise argparse.ArgumentTypeError(f"{value}: {_WHOLE_FORMATIONS}")
    return value


def run(args: argparse.Namespace) -> int:
    print(
        "SITL starting: loading the compiled kernels (the first run on a machine compiles "
        "them, about 15 s) ...",
        file=sys.stderr,
        flush=True,
    )
    from sitl.runtime.loop import Sitl, freeze_setup_objects, install_signal_handlers
    from sitl.runtime.workers import SitlWorkers

    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    config = sitl_config(args)
    signed, key = provision_flash_keys(args, config)
    sitl: Sitl | SitlWorkers
    if args.workers == 1:
        sitl = Sitl(config)
        freeze_setup_objects()  # (the set-up's objects: never walked by the GC again)
        sitl.restart_clock()
    else:
        sitl = SitlWorkers(config, args.workers)
    install_signal_handlers(sitl)
    last = args.api_base + args.vehicles - 1
    workers = f", {args.workers} worker processes" if args.workers > 1 else ""
    print(
        f"SITL ready: {args.vehicles} vehicles{workers}, scenario {config.scenario.name}, "
        f"speed {args.speed:g}x, API {args.host}:{args.api_base}-{last}, "
        f"telemetry to {args.gcs_host}:{args.gcs_port}, links {_links_text(config)}, "
        f"Vicon {_vicon_text(config)}, "
        f"{describe(key) if signed else 'signing as stored in the flash'}",
        flush=True,
    )
    try:
        sitl.run()
    finally:
        sitl.close()
    report = sitl.report()
    stats = report["deadlines"]
    print(
        f"SITL stopped at t={report['sim_time_s']:.2f} s: {stats['ticks']} ticks, "
        f"{stats['missed']} missed deadlines, achieved {stats['achieved_speed']:.2f}x "
        f"(slipped {stats['slipped_s']:.2f} s)",
        file=sys.stderr,
        flush=True,
    )
    return 0


def sitl_config(args: argparse.Namespace) -> SitlConfig:
    """The SITL's configuration from ``formation sitl``'s parsed arguments (the ports
    resolved in ``args``: given, from the environment, or the defaults)."""
    from sitl.runtime.loop import PortConfig, SitlConfig
    from sitl.scenario import load_scenario

    args.api_base = resolve(args.api_base, "FORMATION_API_BASE")
    args.local_base = resolve(args.local_base, "FORMATION_LOCAL_BASE")
    args.gcs_port = resolve(args.gcs_port, "FORMATION_GCS_PORT")
    args.vicon_port = resolve(args.vicon_port, "FORMATION_VICON_PORT")
    ports = PortConfig(args.host, args.gcs_host, args.gcs_port, args.api_base, args.local_base)
    overrides = list(args.overrides)
    bypass = args.links is not None and args.links.lower() == "none"
    if args.links is not None and not bypass:
        overrides.append(f"links.profile={_toml_string(args.links)}")
    config = SitlConfig(
        scenario=load_scenario(args.scenario, overrides),
        flash_dir=args.flash_dir,
        vehicles=args.vehicles,
        speed=args.speed,
        seed=args.seed,
        ports=ports,
        vision=args.vision,
        duration_s=args.duration,
        metrics_path=args.metrics_json,
        truth_metrics=(  # (nobody reads them without a report)
            args.metrics_json is not None if args.truth_metrics is None else args.truth_metrics
        ),
        start_at_s=args.start_at,
        links_bypass=bypass,
        api_bypass=args.api_bypass,
        metrics_from_s=args.metrics_from,
        vicon_host=args.vicon_host,
        vicon_port=args.vicon_port or None,
        control_port=args.control_port,
        vicon_source_port=args.vicon_source_port,
    )
    return config


def provision_flash_keys(
    args: argparse.Namespace, config: SitlConfig
) -> tuple[bool, SigningKey | None]:
    """Install the signing key the options (or a signed scenario) ask for in the flash of
    every FC that has none, saying so on stderr; ``(signed, key)``. Not signed: the FCs
    keep what their flash holds."""
    from firmware_model.mavlink.signing import signing_timestamp
    from sitl.runtime.flash_files import provision_signing

    signed = explicit(args) or config.scenario.signed
    key = resolve_key(args, create_default=signed, user_default=signed)
    if signed:
        for note in provision_signing(
            args.flash_dir, range(1, args.vehicles + 1), key, signing_timestamp(time.time())
        ):
            print(f"signing: {note}", file=sys.stderr, flush=True)
    return signed, key


def _toml_string(text: str) -> str:
    """A TOML basic string of ``text`` (a profile name or path) for a --set override."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _vicon_text(config) -> str:
    if config.vicon_port is None:
        return "off"
    return f"to {config.vicon_host}:{config.vicon_port}"


def _links_text(config) -> str:
    links = config.scenario.links
    if config.links_bypass:
        text = "none (bypassed)"
    else:
        own = {s: v["profile"] for s, v in sorted(links.vehicles.items()) if "profile" in v}
        text = links.profile + "".join(f", vehicle {s} {p}" for s, p in own.items())
    if links.partitions:
        text += ", partitions " + ", ".join(f"{s}@{a:g}-{b:g}s" for s, a, b in links.partitions)
    return text + (", API ports bypass the links" if config.api_bypass else "")
