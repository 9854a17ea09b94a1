"""A SITL fleet for one test: started on free ports, stopped with every port proven free.

:func:`sitl_fleet` (a context manager) and :func:`async_sitl_fleet` (its ``async with``
twin) start ``formation sitl`` for N vehicles - as a subprocess (the default: what a user
runs, isolated from the test process) or in-process (the same loop in a thread: faster to
start, shares the test's interpreter) - and yield a :class:`SitlFleet`: each vehicle's
connection strings, the GCS and control ports, fault injection (:class:`FleetControl`),
waiting helpers and the truth metrics. Leaving the block stops everything and checks that
no process is left and every port of the fleet's block can be bound again
(:class:`~formation_sitl.testing.ports.PortsStillBoundError` otherwise).

A SITL subprocess (and the GCS one) dies with the thread that started it (Linux's
``PR_SET_PDEATHSIG``: SIGTERM, which the SITL handles by closing its sockets), so a test
process killed by SIGKILL leaves nothing running; the port reservations are ``flock``\\ s,
which the kernel drops with the process.

The SITL flies whole formations: a fleet is 5-100 vehicles in groups of five (one leader,
four followers). ``formation sitl`` has no single-vehicle mode; a test that wants one
vehicle takes vehicle 1 (a leader) of a five-vehicle fleet (the ``sitl_vehicle`` fixture).
"""

from __future__ import annotations

import contextlib
import ctypes
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager, contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from firmware_model.mavlink import dialect
from formation_sitl.testing.control import FleetControl
from formation_sitl.testing.ports import PortBlock, PortsStillBoundError, reserve_ports
from formation_sitl.testing.probe import ApiProbe

HOST = "127.0.0.1"
GROUP = 5
MAX_FLEET = 100
READY_TIMEOUT_S = 300.0
SIGNING_OPTIONS = ("--signing-key", "--signing-passphrase", "--unsigned")
"""The `formation sitl` options that choose signing (a fleet adds --unsigned without one)."""
"""Start-up limit: a first run on a machine compiles the numba kernels (15-50 s, several
times that on a loaded machine or with every xdist worker compiling at once)."""
STOP_TIMEOUT_S = 20.0
PORTS_FREE_TIMEOUT_S = 5.0
FORMATION_FLIGHT_MODES = (
    dialect.FORMATION_CUSTOM_MODE_MISSION,
    dialect.FORMATION_CUSTOM_MODE_FORMATION,
)
"""HEARTBEAT.custom_mode of the two modes that fly the formation (docs/protocol.md 6.1)."""
_PR_SET_PDEATHSIG = 1


class SitlStartError(RuntimeError):
    """The SITL (or the GCS) did not come up; the message holds its output."""


class SitlExitError(RuntimeError):
    """The SITL (or the GCS) ended badly: a non-zero exit code or an exception in its thread."""


@dataclass(frozen=True)
class FleetOptions:
    """What to start. Every field has the default a plain ``formation sitl`` has, except
    the ports (free ones), the flash folder (a temporary one) and the truth metrics (on)."""

    vehicles: int = GROUP
    """5-100, a multiple of 5 (whole formations)."""
    scenario: str = "lab"
    """Scenario name (lab, paper) or a TOML path."""
    links: str | None = None
    """Link profile of every vehicle (ideal, esp32, esp32-powersave, degraded, a .toml
    path) or ``"none"`` (no link emulation); None: the scenario's."""
    speed: float = 1.0
    """Simulated/wall time factor."""
    seed: int = 0
    flash_dir: Path | None = None
    """The FCs' parameter flash; None: a temporary folder, removed afterwards."""
    gcs: bool = False
    """Also run ``formation gcs`` on the GCS port (it implies the Vicon stream)."""
    vicon: bool = False
    """The SITL sends the emulated Vicon stream to the fleet's ``vicon_port``."""
    in_process: bool = False
    """Run the SITL loop in a thread of this process instead of a subprocess."""
    start_at_s: float | None = None
    """Arm and start the mission on every FC at this simulated time (``--start-at``)."""
    api_bypass: bool = False
    """API-port traffic skips the emulated links (``--api-bypass``)."""
    overrides: tuple[str, ...] = ()
    """Scenario overrides ``KEY=VALUE`` (``--set``)."""
    control: bool = True
    """The SITL control channel on ``control_port`` (``fleet.control``); ``formation sitl
    --workers`` > 1 runs without one."""
    signing_key: Path | None = None
    """Sign with this key file (``formation keys create``): installed in every FC's flash,
    used by the GCS. None: an unsigned fleet (``formation sitl`` signs the lab by default;
    a test fixture does not, so any client can talk to it)."""
    extra_args: tuple[str, ...] = ()
    """Any other ``formation sitl`` options, appended last (a later option wins)."""
    ready_timeout_s: float = READY_TIMEOUT_S

    def check(self) -> None:
        """ValueError naming the bad option."""
        n = self.vehicles
        if isinstance(n, bool) or not isinstance(n, int) or not GROUP <= n <= MAX_FLEET or n % 5:
            raise ValueError(
                f"vehicles must be a multiple of {GROUP} in {GROUP}-{MAX_FLEET} (the SITL "
                f"flies whole formations of one leader and four followers), got {n!r}"
            )
        if not (isinstance(self.speed, (int, float)) and 0 < self.speed <= 100):
            raise ValueError(f"speed must be a number in (0, 100], got {self.speed!r}")


@dataclass(frozen=True)
class FleetPorts:
    """The block of one fleet: API ports, GCS-link ports, GCS, control, Vicon."""

    base: int
    vehicles: int

    @staticmethod
    def count(vehicles: int) -> int:
        return 2 * vehicles + 3

    @property
    def api_base(self) -> int:
        return self.base

    @property
    def local_base(self) -> int:
        return self.base + self.vehicles

    @property
    def gcs_port(self) -> int:
        return self.base + 2 * self.vehicles

    @property
    def control_port(self) -> int:
        return self.gcs_port + 1

    @property
    def vicon_port(self) -> int:
        return self.gcs_port + 2


@dataclass(frozen=True)
class FleetVehicle:
    """One vehicle's API port and the connection strings that reach it."""

    sysid: int
    api_port: int
    host: str = HOST

    @property
    def pymavlink(self) -> str:
        """For ``pymavlink.mavutil.mavlink_connection(...)``."""
        return f"udpout:{self.host}:{self.api_port}"

    @property
    def mavsdk(self) -> str:
        """For MAVSDK's ``add_any_connection(...)`` / ``System.connect(system_address=...)``."""
        return f"udpout://{self.host}:{self.api_port}"

    @property
    def mavproxy(self) -> str:
        """MAVProxy's option: ``mavproxy.py --master=udpout:HOST:PORT``."""
        return f"--master=udpout:{self.host}:{self.api_port}"


@dataclass
class Timings:
    """Wall seconds of the fleet's life (for the benchmark and failure messages)."""

    start_s: float = 0.0
    """From entering the block to the SITL's sockets bound and its loop running."""
    stop_s: float = 0.0
    """From leaving the block to every process gone and every port free."""


# ---------------------------------------------------------------- the two ways to run it


def _parent_death_signal() -> Callable[[], None] | None:
    """A function the child runs between fork and exec so that the kernel sends it SIGTERM
    when the thread that started it ends (Linux; None elsewhere). libc is looked up here,
    in the parent: a forked child of a threaded process must not dlopen."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def set_signal() -> None:
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))

    return set_signal


_DIE_WITH_PARENT = _parent_death_signal()


class _Child:
    """A ``formation`` subprocess, its output lines, ready when a line starts with ``ready``."""

    def __init__(self, what: str, argv: list[str], ready_prefix: str) -> None:
        self.what = what
        self.lines: list[str] = []
        self.ready = threading.Event()
        self.started = False  # (the ready line seen: not only the output's end)
        self.process = subprocess.Popen(
            [sys.executable, "-m", "formation_cli.main", *argv],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            preexec_fn=_DIE_WITH_PARENT,
        )
        self._reader = threading.Thread(
            target=self._read, args=(ready_prefix,), name=f"{what} output", daemon=True
        )
        self._reader.start()

    def _read(self, ready_prefix: str) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip())
            if line.startswith(ready_prefix):
                self.started = True
                self.ready.set()
        self.ready.set()  # (ended: the waiter sees the exit)

    def wait_ready(self, timeout_s: float) -> None:
        """Until the ready line; SitlStartError with the output if the process ends first or
        ``timeout_s`` passes (it is killed then)."""
        ready = self.ready.wait(timeout_s)
        if ready and self.started and self.process.poll() is None:
            return
        code = self.kill()
        why = f"exited with {code}" if ready else f"did not start within {timeout_s:g} s"
        raise SitlStartError(f"{self.what} {why}:\n" + "\n".join(self.lines))

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout_s: float) -> int:
        """SIGINT (a clean stop), SIGKILL after ``timeout_s``; the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        try:
            code = self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            code = self.kill()
        self._reader.join(timeout=2.0)
        return code

    def kill(self) -> int:
        if self.process.poll() is None:
            self.process.kill()
        code = self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()
        return code


class _Thread:
    """The SITL loop in a thread of this process (``sitl.runtime.loop.Sitl``)."""

    what = "SITL (in-process)"

    def __init__(self, argv: list[str]) -> None:
        from formation_cli.main import build_parser
        from formation_cli.sitl_cmd import provision_flash_keys, sitl_config
        from sitl.runtime.loop import Sitl

        try:
            args = build_parser().parse_args(argv)
        except SystemExit:  # (argparse printed what was wrong)
            raise SitlStartError(f"formation sitl refused the options {argv[1:]}") from None
        config = sitl_config(args)
        provision_flash_keys(args, config)
        self.sitl = Sitl(config)  # (binds every socket: ready when it returns)
        self.lines: list[str] = []
        self.error: BaseException | None = None
        self.sitl.restart_clock()
        self._thread = threading.Thread(target=self._run, name="formation SITL", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            self.sitl.run()
        except BaseException as exc:  # (reported at the teardown)
            self.error = exc
            self.lines.append(f"the SITL loop failed: {exc!r}")

    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self, timeout_s: float) -> int:
        self.sitl.stop_event.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.lines.append(f"the SITL thread did not stop within {timeout_s:g} s")
            return 1
        self.sitl.close()
        return 0 if self.error is None else 1


# ---------------------------------------------------------------- the fleet


@dataclass
class SitlFleet:
    """A running fleet (from :func:`sitl_fleet`): ports, connection strings, helpers."""

    options: FleetOptions
    ports: FleetPorts
    flash_dir: Path
    control: FleetControl
    """Fault injection and status over the SITL control channel."""
    timings: Timings = field(default_factory=Timings)
    exit_codes: dict[str, int] = field(default_factory=dict)
    """Each process's exit code once the fleet is closed (``SITL``, ``GCS``)."""
    _block: PortBlock | None = field(default=None, repr=False)
    _sitl: _Child | _Thread | None = field(default=None, repr=False)
    _gcs: _Child | None = field(default=None, repr=False)
    _closed: bool = field(default=False, repr=False)

    # ------------------------------------------------------------ addresses

    @property
    def vehicles(self) -> list[FleetVehicle]:
        """Every vehicle, in system-id order (1..N)."""
        return [FleetVehicle(s, self.ports.api_base + s - 1) for s in self.sysids]

    @property
    def sysids(self) -> range:
        return range(1, self.options.vehicles + 1)

    def vehicle(self, sysid: int) -> FleetVehicle:
        """Vehicle ``sysid`` (1-based); ValueError outside the fleet."""
        if sysid not in self.sysids:
            raise ValueError(f"no vehicle {sysid} in a fleet of {self.options.vehicles}")
        return FleetVehicle(sysid, self.ports.api_base + sysid - 1)

    @property
    def gcs_port(self) -> int:
        """Where every vehicle sends its telemetry: ``formation gcs`` (``gcs=True``) or
        whatever the test binds there (e.g. ``udpin:127.0.0.1:PORT``)."""
        return self.ports.gcs_port

    @property
    def vicon_port(self) -> int | None:
        """Where the Vicon stream goes (None: off)."""
        on = self.options.vicon or self.options.gcs
        return self.ports.vicon_port if on else None

    @property
    def control_port(self) -> int:
        return self.ports.control_port

    @property
    def output(self) -> str:
        """What the SITL (and GCS) printed so far."""
        lines = list(self._sitl.lines) if self._sitl is not None else []
        if self._gcs is not None:
            lines += ["-- GCS --", *self._gcs.lines]
        return "\n".join(lines)

    # ------------------------------------------------------------ helpers

    def wait_heartbeats(self, timeout_s: float = 10.0) -> float:
        """Wait until every vehicle answered a HEARTBEAT on its API port; the wall seconds
        it took (TimeoutError naming the silent ones)."""
        return self._wait_heartbeats(list(self.sysids), timeout_s)

    def _wait_heartbeats(self, sysids: list[int], timeout_s: float) -> float:
        t0 = time.monotonic()
        heard: set[int] = set()
        probe = ApiProbe(HOST, [self.vehicle(s).api_port for s in sysids], sysids)

        def done(source: int, msg: Any) -> bool:
            if msg.get_type() == "HEARTBEAT":
                heard.add(source)
            return heard >= set(sysids)

        try:
            with _named_timeout(lambda: f"silent: {sorted(set(sysids) - heard)}"):
                probe.until(done, timeout_s, "HEARTBEAT from every vehicle")
        finally:
            probe.close()
        return time.monotonic() - t0

    def wait_in_formation(
        self, sysid: int, timeout_s: float = 60.0, max_path_error_m: float | None = None
    ) -> None:
        """Wait until vehicle ``sysid`` flies the formation (its HEARTBEAT shows MISSION or
        FORMATION), and with
        ``max_path_error_m`` also a FORMATION_STATUS within that distance of its lane."""
        in_mode = False

        def done(source: int, msg: Any) -> bool:
            nonlocal in_mode
            if source != sysid:
                return False
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                in_mode = msg.custom_mode in FORMATION_FLIGHT_MODES
            if not in_mode:
                return False
            if max_path_error_m is None:
                return True
            return kind == "FORMATION_STATUS" and abs(msg.path_error) <= max_path_error_m

        what = f"vehicle {sysid} in formation" + (
            f" within {max_path_error_m:g} m" if max_path_error_m is not None else ""
        )
        probe = ApiProbe(HOST, [self.vehicle(sysid).api_port], [sysid])
        try:
            probe.until(done, timeout_s, what)
        finally:
            probe.close()

    def report(self) -> dict:
        """The SITL's report so far (``formation sitl --metrics-json``'s content)."""
        return self.control.request("metrics")

    def truth_metrics(self) -> list[dict]:
        """The followers' truth metrics so far (one row per follower: path, arc, heading
        errors, broadcast counts; docs/sitl.md); empty rows before the formation starts."""
        return list(self.report()["followers"])

    @property
    def pids(self) -> list[int]:
        """Process ids of the fleet's subprocesses (SITL, GCS; none in-process)."""
        return [c.process.pid for c in (self._sitl, self._gcs) if isinstance(c, _Child)]

    def sitl_alive(self) -> bool:
        return self._sitl is not None and self._sitl.alive()

    # ------------------------------------------------------------ life

    def _launch(self) -> None:
        """Start the subprocess(es) (quick) or, in-process, the whole SITL (slow)."""
        if self.options.gcs:
            self._gcs = _Child("GCS", self._gcs_argv(), "GCS ready")
        if not self.options.in_process:
            self._sitl = _Child("SITL", self._sitl_argv(), "SITL ready")

    def _await_ready(self) -> None:
        timeout = self.options.ready_timeout_s
        if self.options.in_process:
            self._sitl = _Thread(self._sitl_argv())
        else:
            assert isinstance(self._sitl, _Child)
            self._sitl.wait_ready(timeout)
        if self._gcs is not None:
            self._gcs.wait_ready(timeout)

    def _sitl_argv(self) -> list[str]:
        o, p = self.options, self.ports
        argv = [
            "sitl",
            "--vehicles", str(o.vehicles),
            "--scenario", o.scenario,
            "--speed", repr(float(o.speed)),
            "--seed", str(o.seed),
            "--host", HOST, "--gcs-host", HOST,
            "--api-base", str(p.api_base),
            "--local-base", str(p.local_base),
            "--gcs-port", str(p.gcs_port),
            *(("--control-port", str(p.control_port)) if o.control else ()),
            "--vicon-port", str(self.vicon_port or 0),
            "--flash-dir", str(self.flash_dir),
            "--truth-metrics",
        ]  # fmt: skip
        if o.links is not None:
            argv += ["--links", o.links]
        if o.start_at_s is not None:
            argv += ["--start-at", repr(float(o.start_at_s))]
        if o.api_bypass:
            argv.append("--api-bypass")
        for item in o.overrides:
            argv += ["--set", item]
        return argv + self._signing_argv() + list(o.extra_args)

    def _signing_argv(self) -> list[str]:
        """The fleet's signing options, unless ``extra_args`` already holds one."""
        if any(arg.split("=")[0] in SIGNING_OPTIONS for arg in self.options.extra_args):
            return []
        key = self.options.signing_key
        return ["--unsigned"] if key is None else ["--signing-key", str(key)]

    def _gcs_argv(self) -> list[str]:
        p = self.ports
        return [
            "gcs",
            "--port", str(p.gcs_port),
            "--vicon-port", str(p.vicon_port),
            "--api-base", str(p.api_base),
            *self._signing_argv(),
        ]  # fmt: skip

    def close(self) -> None:
        """Stop the SITL and GCS, then prove every process gone and every port free
        (SitlExitError / PortsStillBoundError otherwise). Idempotent; ``output`` and
        ``exit_codes`` stay readable."""
        if self._closed:
            return
        self._closed = True
        t0 = time.monotonic()
        problems: list[str] = []
        self.control.close()
        for child in (self._gcs, self._sitl):
            if child is None:
                continue
            code = child.stop(STOP_TIMEOUT_S)
            self.exit_codes[child.what.split()[0]] = code
            if code != 0:
                tail = "\n".join(child.lines[-30:])
                problems.append(f"{child.what} exited with {code}:\n{tail}")
            if child.alive():
                problems.append(f"{child.what} is still running")
        if self._block is not None:
            still = _wait_ports_free(self._block, PORTS_FREE_TIMEOUT_S)
            self._block.release()
            self._block = None
            if still:
                raise PortsStillBoundError(f"ports still bound after the teardown: {still}")
        self.timings.stop_s = time.monotonic() - t0
        if problems:
            raise SitlExitError("\n".join(problems))


@contextlib.contextmanager
def _named_timeout(detail: Any) -> Iterator[None]:
    """Re-raise a TimeoutError with ``detail()`` appended."""
    try:
        yield
    except TimeoutError as exc:
        raise TimeoutError(f"{exc} ({detail()})") from None


def _wait_ports_free(block: PortBlock, timeout_s: float) -> list[int]:
    """The block's ports still bound after up to ``timeout_s`` (a socket closing in another
    thread or process may take a moment)."""
    deadline = time.monotonic() + timeout_s
    while True:
        still = block.bound_ports()
        if not still or time.monotonic() >= deadline:
            return still
        time.sleep(0.05)


def _prepare(options: FleetOptions, stack: contextlib.ExitStack) -> SitlFleet:
    options.check()
    block = reserve_ports(FleetPorts.count(options.vehicles))
    stack.callback(block.release)  # (also if the start fails)
    if options.flash_dir is None:
        flash = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sitl-flash-")))
    else:
        flash = Path(options.flash_dir)
    ports = FleetPorts(block.base, options.vehicles)
    control = FleetControl(ports.control_port, HOST)
    return SitlFleet(options, ports, flash, control, _block=block)


def _resolve(options: FleetOptions | None, kwargs: dict[str, Any]) -> FleetOptions:
    base = options if options is not None else FleetOptions()
    return replace(base, **kwargs) if kwargs else base


@contextmanager
def sitl_fleet(options: FleetOptions | None = None, **kwargs: Any) -> Iterator[SitlFleet]:
    """A running fleet for the block: ``with sitl_fleet(vehicles=5, links="esp32") as f:``.

    ``kwargs`` are :class:`FleetOptions` fields (overriding ``options``). On leaving the
    block, :meth:`SitlFleet.close` stops everything and checks the ports; a failure there
    is raised unless the block itself raised (its exception then wins).
    """
    opts = _resolve(options, kwargs)
    with contextlib.ExitStack() as stack:
        t0 = time.monotonic()
        fleet = _prepare(opts, stack)
        try:
            fleet._launch()
            fleet._await_ready()
        except BaseException:
            with contextlib.suppress(Exception):
                fleet.close()
            raise
        fleet.timings.start_s = time.monotonic() - t0
        try:
            yield fleet
        except BaseException:
            with contextlib.suppress(Exception):
                fleet.close()
            raise
        fleet.close()


@asynccontextmanager
async def async_sitl_fleet(
    options: FleetOptions | None = None, **kwargs: Any
) -> AsyncIterator[SitlFleet]:
    """:func:`sitl_fleet` for ``async with``: the waits run in a worker thread, so the event
    loop keeps running (a MAVSDK or other asyncio client can connect meanwhile). The
    subprocesses are started from the event loop's thread (they die with it)."""
    import asyncio

    opts = _resolve(options, kwargs)
    with contextlib.ExitStack() as stack:
        t0 = time.monotonic()
        fleet = _prepare(opts, stack)
        try:
            fleet._launch()
            await asyncio.to_thread(fleet._await_ready)
        except BaseException:
            with contextlib.suppress(Exception):
                await asyncio.to_thread(fleet.close)
            raise
        fleet.timings.start_s = time.monotonic() - t0
        try:
            yield fleet
        except BaseException:
            with contextlib.suppress(Exception):
                await asyncio.to_thread(fleet.close)
            raise
        await asyncio.to_thread(fleet.close)
