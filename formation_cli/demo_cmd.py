"""``formation demo``: the SITL, the ground station and the web view in one command.

It starts the SITL as a subprocess in a session of its own (the scenario's vehicles on a
free block of ports, or on exactly the ports given: ``--api-base`` ...; lab: esp32 links,
the Vicon stream on, ``--vision mavlink``; paper: no mocap, ``--vision internal``), runs
the ground station in this process (lab: Vicon in, ellipse fit, 20 Hz uplink, pose
forwarding; paper: the mission ellipse to every FC at rates scaled by ``--speed``), serves
the web view and then flies the mission as an operator would, through the operator API:
upload the scenario's formation mission, arm, start. It runs until Ctrl-C (or
``--duration`` seconds of simulated time), then shuts everything down (nothing stays
bound) and prints the SITL's truth metrics, checked against the scenario's thresholds
(exit 1 if one is missed; a flight shorter than the metrics window is "not checked").

``--replay FILE`` plays a .tlog into the view instead (no SITL, no GCS).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from formation_cli.arg_types import DURATION_S, PORT, PORT_OR_OFF, SEED, SPEED
from formation_cli.ports import resolve
from formation_cli.signing_args import add_signing_args, describe, resolve_key, write_key_file

if TYPE_CHECKING:  # (imported where used: the CLI starts without them)
    from gcs.operator import FormationMission, Operator
    from gcs.web.scene import SceneConfig
    from sitl.scenario import Scenario

log = logging.getLogger("formation.demo")

READY_TIMEOUT_S = 120.0
TRUTH_PERIOD_S = 0.01
"""The SITL samples its truth and estimator metrics at 100 Hz."""
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130
ELLIPSE_RATE_HZ = 20.0
HEARTBEAT_RATE_HZ = 1.0
METRIC_COLUMNS = (
    ("max_path_error_m", "path max m", "{:.3f}"),
    ("rms_path_error_m", "path rms m", "{:.3f}"),
    ("max_arc_error_m", "arc max m", "{:.3f}"),
    ("rms_arc_error_m", "arc rms m", "{:.3f}"),
    ("neighbour_estimate_error_max_m", "nb err m", "{:.3f}"),
    ("trigger_rate_hz", "trig Hz", "{:.2f}"),
    ("delivery_ratio", "delivered", "{:.0%}"),
    ("samples", "samples", "{:d}"),
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="SITL + ground station + live 3D web view; flies the mission (Ctrl-C stops)",
        description=(
            "Start the SITL (a subprocess), the ground station and the web view, upload the "
            "scenario's formation mission, arm and start the fleet through the operator API, "
            "print the view's URL and run until Ctrl-C or --duration. On exit: the SITL's "
            "truth metrics against the scenario's thresholds (exit 1 if one is missed)."
        ),
    )
    p.add_argument("--scenario", default="lab", help="lab (default) or paper, or a TOML path")
    p.add_argument(
        "--links",
        default=None,
        help="link profile of every vehicle (lab: esp32; paper: the scenario's, ideal)",
    )
    p.add_argument("--speed", type=SPEED, default=1.0, help="simulated/wall time factor (1)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of every random stream (0)")
    p.add_argument("--duration", type=DURATION_S, help="stop after this many simulated seconds")
    p.add_argument("--headless", action="store_true", help="no web view")
    p.add_argument("--view-host", default="127.0.0.1", help="web view address (127.0.0.1)")
    p.add_argument(
        "--view-port",
        type=PORT_OR_OFF,
        help="web view TCP port; 0: any free one (8080, or $FORMATION_VIEW_PORT)",
    )
    ports = p.add_argument_group(
        "ports",
        "Every UDP socket of the demo (the SITL's, the ground station's, the operator's) on "
        "127.0.0.1; with --api-base P and N vehicles they are P .. P+2N+5 (docs/web_view.md, "
        "section 1); without it, a free block.",
    )
    ports.add_argument(
        "--api-base", type=PORT, help="API port of vehicle 1 (vehicle s at +s-1); the block's start"
    )
    ports.add_argument(
        "--local-base", type=PORT, help="the FCs' telemetry source ports (API_BASE+N)"
    )
    ports.add_argument(
        "--gcs-port", type=PORT, help="the ground station's MAVLink port (API_BASE+2N)"
    )
    ports.add_argument(
        "--vicon-port", type=PORT, help="the Vicon stream's port at the GCS (API_BASE+2N+1)"
    )
    ports.add_argument("--control-port", type=PORT, help="the SITL control channel (API_BASE+2N+2)")
    p.add_argument(
        "--allow-remote-view",
        action="store_true",
        help="let --view-host be beyond loopback (the view is then reachable from the network)",
    )
    p.add_argument("--replay", type=Path, metavar="FILE", help="play a .tlog into the view")
    p.add_argument(
        "--replay-speed", type=SPEED, default=1.0, help="replay time factor of --replay (1)"
    )
    p.add_argument("--tlog", type=Path, help="record the operator's MAVLink traffic here")
    p.add_argument("--metrics-json", type=Path, help="write the SITL's truth metrics here")
    p.add_argument(
        "--no-start",
        action="store_true",
        help="upload the mission but do not arm/start (use the view's buttons)",
    )
    p.add_argument(
        "--assign-slots",
        action="store_true",
        help="give the followers the places of least arc travel from where they are, on upload",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario value, repeatable (as formation sitl --set)",
    )
    add_signing_args(p, "; created on first use. The demo is signed unless --unsigned")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    p.set_defaults(func=run)


# --------------------------------------------------------------------------- ports


def free_udp_block(count: int, start: int = 20000, stop: int = 60000) -> int:
    """The first port of ``count`` consecutive free UDP ports on loopback."""
    base = start
    while base + count < stop:
        socks = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            base += count + 1
        finally:
            for s in socks:
                s.close()
    raise OSError(f"no block of {count} free UDP ports in {start}-{stop}")


@dataclass(frozen=True)
class DemoPorts:
    """The UDP ports of one demo, all on 127.0.0.1: the SITL's (API, telemetry source,
    Vicon source, control channel), the ground station's (MAVLink, Vicon) and the demo's own
    client sockets (operator, SITL control client). With N vehicles the default layout from
    ``api_base`` is: API N, local N, then gcs, vicon, control, vicon_source, operator,
    control_client (2N + 6 ports)."""

    api_base: int
    local_base: int
    gcs: int
    vicon: int
    control: int
    vicon_source: int
    operator: int
    control_client: int
    vehicles: int

    @classmethod
    def block_size(cls, vehicles: int) -> int:
        return 2 * vehicles + 6

    @classmethod
    def layout(cls, base: int, vehicles: int, **given: int | None) -> DemoPorts:
        """The default layout from ``base``; ``given`` (not None) replaces single ports."""
        n = vehicles
        ports = {
            "api_base": base,
            "local_base": base + n,
            "gcs": base + 2 * n,
            "vicon": base + 2 * n + 1,
            "control": base + 2 * n + 2,
            "vicon_source": base + 2 * n + 3,
            "operator": base + 2 * n + 4,
            "control_client": base + 2 * n + 5,
        }
        ports.update({k: v for k, v in given.items() if v is not None})
        return cls(vehicles=n, **ports)

    @classmethod
    def free(cls, vehicles: int) -> DemoPorts:
        start = 21000 + (int(time.time()) % 200) * 100
        return cls.layout(free_udp_block(cls.block_size(vehicles), start=start), vehicles)

    def udp_ports(self) -> dict[str, range]:
        """Every UDP port of the demo, by role (the vehicles' ranges as ranges)."""
        n = self.vehicles
        one = {
            name: range(getattr(self, name), getattr(self, name) + 1)
            for name in ("gcs", "vicon", "control", "vicon_source", "operator", "control_client")
        }
        return {
            "api": range(self.api_base, self.api_base + n),
            "local": range(self.local_base, self.local_base + n),
            **one,
        }

    def check(self) -> None:
        """Every port is a port, no two roles share one, and each is free (ValueError /
        OSError naming the port, before anything starts)."""
        owner: dict[int, str] = {}
        for name, ports in self.udp_ports().items():
            if ports.start < 1 or ports.stop > 65536:
                raise ValueError(
                    f"demo ports: {name} {ports.start}-{ports.stop - 1} is not in 1-65535"
                )
            for port in ports:
                if port in owner:
                    raise ValueError(
                        f"demo ports: {port} is both the {owner[port]} and the {name} port"
                    )
                owner[port] = name
        for port, name in owner.items():
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("127.0.0.1", port))
            except OSError as exc:
                raise OSError(exc.errno, f"demo ports: the {name} port {port} is taken") from None
            finally:
                s.close()


def demo_ports(args: argparse.Namespace, vehicles: int) -> DemoPorts:
    """The demo's ports from the options (a free block without --api-base), checked."""
    given = {
        "local_base": args.local_base,
        "gcs": args.gcs_port,
        "vicon": args.vicon_port,
        "control": args.control_port,
    }
    if args.api_base is None:
        if any(v is not None for v in given.values()):
            raise ValueError(
                "--local-base, --gcs-port, --vicon-port, --control-port need --api-base"
            )
        return DemoPorts.free(vehicles)
    ports = DemoPorts.layout(args.api_base, vehicles, **given)
    ports.check()
    return ports


# --------------------------------------------------------------------------- SITL process


def _child_setup() -> None:
    """In the SITL child before exec: SIGTERM when the demo dies (Linux), so that a killed
    demo never leaves a SITL behind on its ports."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None).prctl(pr_set_pdeathsig, signal.SIGTERM)


class SitlProcess:
    """``formation sitl`` as a child process, its output kept.

    It runs in a session of its own, so the terminal's Ctrl-C (SIGINT to the foreground
    process group) reaches only the demo, which then stops the SITL with one SIGINT of its
    own: the SITL writes its metrics and exits 0 (a second SIGINT could end it before).
    """

    def __init__(self, cmd: list[str]) -> None:
        self.cmd = cmd
        self.lines: list[str] = []
        self.process = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            preexec_fn=_child_setup,
        )
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip())
            log.debug("sitl: %s", line.rstrip())
            if line.startswith("SITL ready"):
                self._ready.set()
        self._ready.set()

    def wait_ready(self, stop: threading.Event, timeout_s: float = READY_TIMEOUT_S) -> bool:
        """True once the SITL is ready; False if ``stop`` was set first (Ctrl-C while it
        starts); RuntimeError with its output if it exited or took too long."""
        deadline = time.monotonic() + timeout_s
        while not self._ready.wait(0.1):
            if stop.is_set():
                return False
            if time.monotonic() > deadline:
                break
        if not self._ready.is_set() or self.process.poll() is not None:
            self.stop()
            raise RuntimeError("the SITL did not start:\n" + "\n".join(self.lines[-20:]))
        return True

    def stop(self, timeout_s: float = 30.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        try:
            return self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()


# --------------------------------------------------------------------------- pieces


def formation_mission(scenario: Scenario) -> FormationMission:
    """The scenario's formation mission (gcs.operator.FormationMission) for every vehicle."""
    from gcs.operator import FormationMission

    p = scenario.path
    lanes = {k + 2: f.lane_m for k, f in enumerate(scenario.followers)}
    slots = {k + 2: f.slot_m for k, f in enumerate(scenario.followers)}
    return FormationMission(
        ellipse=p.ellipse,
        altitude_m=1.5,
        speed_mps=float(scenario.control.get("FORM_U0", 0.0)),
        lanes_m={1: 0.0, **lanes},
        slots_m={1: 0.0, **slots},
        direction=p.direction,
    )


async def assigned_places(op: Operator, mission: FormationMission) -> FormationMission:
    """``mission`` with the places of least arc travel from the vehicles' last positions."""
    return mission.with_assigned_places(op.positions(op.select("all")))


def scene_config(scenario: Scenario, lab_scale: bool) -> SceneConfig:
    """The view's scene for a scenario: the hall and cameras, lanes, slots, topology."""
    from gcs.web.scene import CameraSpec, SceneConfig, topology_listeners
    from sitl.runtime.vicon_feed import vicon_config

    slots = {k + 2: (f.lane_m, f.slot_m) for k, f in enumerate(scenario.followers)}
    listeners = topology_listeners(scenario.topology.build(len(scenario.followers)))
    p = scenario.path.ellipse
    framing: dict[str, Any] = {  # the initial camera frames the path
        "focus_m": (p.center_x_m, p.center_y_m, 1.2 if lab_scale else 0.0),
        "view_extent_m": 2.2 * max(p.semi_major_m, p.semi_minor_m) + 1.0,
    }
    if lab_scale:
        v = scenario.vicon
        cams = tuple(CameraSpec(c.name, c.position_m, c.look_at_m) for c in vicon_config(v).cameras)
        return SceneConfig(v.hall_x_m, v.hall_y_m, v.camera_height_m, cams, slots, listeners,
                           scenario.path.direction, **framing)  # fmt: skip
    e = scenario.path.ellipse
    size = 2.6 * max(e.semi_major_m, e.semi_minor_m) + 2.0 * max(
        abs(e.center_x_m), abs(e.center_y_m)
    )
    return SceneConfig(
        hall_x_m=size,
        hall_y_m=size,
        hall_z_m=0.0,
        cameras=(),
        slots=slots,
        listeners=listeners,
        direction=scenario.path.direction,
        vehicle_scale=size / 12.0,
        **framing,
    )


def formation_seconds(metrics: dict) -> dict[int, float]:
    """Each FC's time in formation (its estimator samples while in formation, 100 Hz)."""
    return {int(e["id"]): e["samples"] * TRUTH_PERIOD_S for e in metrics.get("estimators", [])}


def print_metrics(metrics: dict, thresholds, after_s: float, out=sys.stdout) -> list[str]:
    """The truth metrics table and the threshold check; returns the failures.

    A follower that flew in formation for less than ``after_s`` (the run was stopped before
    its metrics began) has nothing to check: it is listed as not checked, not as failed;
    one that never got into formation fails.
    """
    from sitl.batch.metrics import check_sitl_rows

    rows = metrics.get("followers", [])
    print(
        f"\nSITL truth metrics ({metrics.get('scenario')}, {metrics.get('sim_time_s', 0):.1f} s "
        f"simulated, from {after_s:g} s after each follower's formation start):",
        file=out,
    )
    header = "  id " + " ".join(f"{title:>11}" for _, title, _ in METRIC_COLUMNS)
    print(header, file=out)
    for r in rows:
        cells = []
        for key, _, fmt in METRIC_COLUMNS:
            value = r.get(key) if r.get("samples") or key == "samples" else None
            cells.append(f"{'-' if value is None else fmt.format(value):>11}")
        print(f"  {r['id']:>2} " + " ".join(cells), file=out)
    th = thresholds
    print(
        f"thresholds: path <= {th.path_error_m} m, arc <= {th.arc_error_m} m, "
        f"neighbour error < {th.neighbour_error_m} m, mean interval >= "
        f"{th.min_mean_interval_s} s",
        file=out,
    )
    flown = formation_seconds(metrics)
    early = [r for r in rows if not r.get("samples") and flown.get(int(r["id"]), 0.0) > 0.0]
    failures = check_sitl_rows([r for r in rows if r not in early], th, after_s)
    deadlines = metrics.get("deadlines", {})
    print(
        f"SITL deadlines: {deadlines.get('missed', '?')} missed of {deadlines.get('ticks', '?')}",
        file=out,
    )
    if early:
        times = [flown[int(r["id"])] for r in early]
        print(
            f"not checked: vehicles {', '.join(str(r['id']) for r in early)} flew "
            f"{min(times):.1f}-{max(times):.1f} s in formation, less than the {after_s:g} s "
            "after which the metrics start",
            file=out,
        )
    if failures:
        print("FAILED:\n  " + "\n  ".join(failures), file=out)
    elif early and len(early) == len(rows):
        print("no threshold checked: fly longer than that for a verdict", file=out)
    else:
        print("all thresholds met" + (" by the followers checked" if early else ""), file=out)
    return failures


VISION_SENSOR = 128  # MAV_SYS_STATUS_SENSOR_VISION_POSITION
AHRS = 2097152  # MAV_SYS_STATUS_AHRS: the estimator is healthy
BOOT = 1  # MAV_STATE_BOOT (HEARTBEAT.system_status; the mode shows HOLD while booting)


def _ready(state) -> bool:
    """Booted, and its SYS_STATUS says the estimator (and the vision fix, if it has one)
    is healthy."""
    if state is None or state.system_status == BOOT:
        return False
    sys_status = state.last.get("SYS_STATUS")
    if sys_status is None:
        return False
    health = sys_status.onboard_control_sensors_health
    vision = sys_status.onboard_control_sensors_present & VISION_SENSOR
    return bool(health & AHRS) and (not vision or bool(health & VISION_SENSOR))


async def wait_until_ready(op, timeout_s: float) -> list[int]:
    """Wait until every vehicle has booted and reports a healthy vision fix (what an
    operator checks before arming); returns those not ready after ``timeout_s``."""
    import asyncio

    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        waiting = [k for k in op.select("all") if not _ready(op.vehicle_state(k))]
        if not waiting or loop.time() >= deadline:
            return waiting
        await asyncio.sleep(0.1)


def _report(action: str, results: dict) -> bool:
    bad = {k: r for k, r in results.items() if not r.ok}
    text = "ok" if not bad else "; ".join(f"{k}: {r.detail}" for k, r in sorted(bad.items()))
    print(f"{action}: {len(results) - len(bad)}/{len(results)} {text}", flush=True)
    return not bad


# --------------------------------------------------------------------------- run


def wall_clock_rates(speed: float) -> dict[str, Any]:
    """GcsConfig rates for a ground station without mocap (paper scale): its clock is then
    the wall clock, so the 20 Hz ellipse and the 1 Hz heartbeat are multiplied by the
    SITL's speed factor to stay 20 Hz and 1 Hz of simulated time (capped at 120 Hz and
    10 Hz: above 6x the ellipse is 120 / speed Hz of simulated time, still well inside the
    FCs' 1 s FS_ELL_TIMEOUT up to about 50x)."""
    return {
        "ellipse_rate_hz": min(120.0, ELLIPSE_RATE_HZ * speed),
        "heartbeat_rate_hz": min(10.0, HEARTBEAT_RATE_HZ * speed),
    }


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    if not args.verbose:  # the fitter's start-up notices are expected; keep the console clean
        logging.getLogger("gcs.ellipse_fit").setLevel(logging.ERROR)
    args.view_port = resolve(args.view_port, "FORMATION_VIEW_PORT")
    if not args.headless:  # before the SITL starts
        from gcs.web.access import check_view_host

        check_view_host(args.view_host, args.allow_remote_view)
    if args.replay is not None:
        return run_replay(args)
    return run_live(args)


def _install_stop(stop: threading.Event) -> None:
    def handler(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def _start_view(args, slot, scene):
    from gcs.web.view import ViewConfig, WebView

    config = ViewConfig(
        host=args.view_host, port=args.view_port, scene=scene, allow_remote=args.allow_remote_view
    )
    view = WebView(slot, config)
    if args.view_port and view.port != args.view_port:
        print(f"view: port {args.view_port} is taken, serving on {view.port}", file=sys.stderr)
    return view.start()


def run_replay(args: argparse.Namespace) -> int:
    from gcs.web.replay import TlogReplay
    from gcs.web.scene import SceneConfig
    from gcs.web.state import SnapshotSlot

    if not args.replay.is_file():
        raise ValueError(f"--replay: no such file: {args.replay}")
    slot = SnapshotSlot()
    replay = TlogReplay(args.replay, slot, speed=args.replay_speed)
    stop = threading.Event()
    _install_stop(stop)
    view = _start_view(args, slot, SceneConfig())
    replay.start()
    print(f"replaying {args.replay} ({replay.duration_s:.1f} s) at {view.url}", flush=True)
    try:
        limit = args.duration
        stop.wait(limit)
    finally:
        replay.stop()
        view.stop()
    return 0


def run_live(args: argparse.Namespace) -> int:
    from gcs.app import GcsConfig, GroundStation
    from gcs.mavlink_link import VIEW_OPERATOR_LINK_ID
    from gcs.operator import OperatorThread
    from sitl.scenario import load_scenario

    scenario = load_scenario(args.scenario, list(args.overrides))
    e = scenario.path.ellipse
    lab_scale = max(e.semi_major_m, e.semi_minor_m) < 5.0
    links = args.links or ("esp32" if lab_scale else None)
    n = 1 + len(scenario.followers)
    ports = demo_ports(args, n)
    key = resolve_key(args, create_default=True)
    stop = threading.Event()
    _install_stop(stop)
    failures: list[str] = []
    operator_ok = True
    with ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="formation-demo-")))
        metrics_path = args.metrics_json or tmp / "metrics.json"
        cmd = [
            sys.executable, "-m", "formation_cli.main", "sitl",
            "--scenario", args.scenario,
            "--vehicles", str(n),
            "--speed", str(args.speed),
            "--seed", str(args.seed),
            "--api-base", str(ports.api_base),
            "--local-base", str(ports.local_base),
            "--gcs-port", str(ports.gcs),
            "--control-port", str(ports.control),
            "--vicon-source-port", str(ports.vicon_source),
            "--flash-dir", str(tmp / "flash"),
            "--metrics-json", str(metrics_path),
        ]  # fmt: skip
        if lab_scale:
            cmd += ["--vision", "mavlink", "--vicon-port", str(ports.vicon)]
        else:
            cmd += ["--vision", "internal", "--vicon-port", "0"]
        if links:
            cmd += ["--links", links]
        if args.duration is not None:
            cmd += ["--duration", str(args.duration)]
        if key is None:
            cmd += ["--unsigned"]
        else:  # (a file: a key on a command line is visible in ps)
            write_key_file(tmp / "signing.key", key)
            cmd += ["--signing-key", str(tmp / "signing.key")]
        print(f"signing: {describe(key)}", flush=True)
        for override in args.overrides:
            cmd += ["--set", override]
        print("starting the SITL (its first run on a machine compiles the kernels, about "
              "15 s) ...", flush=True)  # fmt: skip
        sitl = SitlProcess(cmd)
        stack.callback(sitl.stop)
        if not sitl.wait_ready(stop):
            print("interrupted before the SITL was ready", file=sys.stderr)
            return EXIT_INTERRUPTED
        print(sitl.lines[-1], flush=True)

        gcs_mission = replace(scenario.path.ellipse, center_z_m=1.5)
        gcs_config = GcsConfig(port=ports.gcs, vicon_port=ports.vicon, mission=gcs_mission,
                               signing_key=key,
                               **({} if lab_scale else wall_clock_rates(args.speed)))  # fmt: skip
        gcs = GroundStation(gcs_config)
        stack.callback(gcs.close)
        op = OperatorThread.start(
            api_host="127.0.0.1",
            api_base=ports.api_base,
            count=n,
            tlog_path=args.tlog,
            bind=("127.0.0.1", ports.operator),
            signing_key=key,
            link_id=VIEW_OPERATOR_LINK_ID,
        )
        stack.callback(op.close)
        if not args.headless:
            from gcs.web.session import GcsViewSession

            session = GcsViewSession.start(
                gcs,
                host=args.view_host,
                port=args.view_port,
                allow_remote=args.allow_remote_view,
                scene=scene_config(scenario, lab_scale),
                operator=op,
                vehicles=tuple(range(1, n + 1)),
                sitl_control_port=ports.control,
                sitl_client_port=ports.control_client,
                mission_defaults={
                    "center_x_m": e.center_x_m,
                    "center_y_m": e.center_y_m,
                    "semi_major_m": e.semi_major_m,
                    "semi_minor_m": e.semi_minor_m,
                    "speed_mps": float(scenario.control.get("FORM_U0", 0.5)),
                },
            )
            stack.callback(session.close)
            view = session.view
            if args.view_port and view.port != args.view_port:
                print(f"view: port {args.view_port} is taken, using {view.port}", file=sys.stderr)
            print(f"web view: {view.url}", flush=True)  # with the operator token
        gcs_stop = threading.Event()
        gcs_thread = threading.Thread(target=gcs.run, args=(gcs_stop,), name="gcs", daemon=True)
        gcs_thread.start()

        def stop_gcs() -> None:
            gcs_stop.set()
            gcs_thread.join(10.0)

        stack.callback(stop_gcs)
        silent = op.call(lambda o: o.wait_heartbeats("all", 15.0), 30.0)
        if silent:
            raise RuntimeError(f"no heartbeat from vehicles {silent}")
        waiting = op.call(lambda o: wait_until_ready(o, 30.0), 60.0)
        if waiting:
            print(f"no healthy vision fix after 30 s: vehicles {waiting}", file=sys.stderr)
        mission = formation_mission(scenario)
        if args.assign_slots:
            mission = op.call(lambda o: assigned_places(o, mission), 10)
            places = ", ".join(
                f"{k}: lane {mission.lane_m(k):g} slot {mission.slot_m(k):g}"
                for k in range(2, n + 1)
            )
            print(f"slots assigned (least arc travel): {places}", flush=True)
        operator_ok &= _report("upload mission", op.call(lambda o: o.upload_mission(mission), 60))
        if not args.no_start and operator_ok:
            operator_ok &= _report("arm", op.call(lambda o: o.arm("all"), 30))
            operator_ok &= _report("start", op.call(lambda o: o.start_formation("all"), 30))
        print("running; Ctrl-C stops" + ("" if args.duration is None else
              f" (or after {args.duration:g} s simulated)"), flush=True)  # fmt: skip
        while not stop.is_set() and sitl.process.poll() is None:
            stop.wait(0.2)
        # the SITL first (it writes the metrics); leaving the stack then closes the view,
        # the GCS's loop and sockets, and the operator
        code = sitl.stop()
        if code != 0:
            print(f"the SITL exited with {code}:\n" + "\n".join(sitl.lines[-20:]), file=sys.stderr)
            return EXIT_FAILED
        metrics = json.loads(metrics_path.read_text())
        failures = print_metrics(metrics, scenario.thresholds, scenario.metrics_after_s)
    return EXIT_FAILED if failures or not operator_ok else 0
