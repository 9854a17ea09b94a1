"""The SITL process: the world, N emulated flight controllers, their Wi-Fi medium and UDP edges.

One single-threaded loop owns simulated time. Every tick (200 Hz simulated) it advances
each vehicle (physics, sensors, estimator, guidance at 100 Hz) and each FC endpoint
(mode machine, services, telemetry); between ticks it waits on the sockets and handles
datagrams at the current simulated time. Ticks are paced at ``speed`` times wall time;
a tick that runs more than the miss budget late counts as a missed deadline.

Ports (all configurable, docs/protocol.md): vehicle with system id s (1-based) binds its
API port ``api_base + s - 1`` (14540 for vehicle 1, answering whoever talks to it) and its
GCS-link port ``local_base + s - 1``, which sends to the GCS at ``gcs_host:gcs_port``
(14550).

Every datagram between those UDP edges and the FCs, and every FC-to-FC event-triggered
broadcast, crosses the Wi-Fi medium (``sitl/links/medium.py``, docs/links.md) as MAVLink bytes:
the FC's packets go up its ESP32 bridge link (UART, batching, radio) to the edge, and its
broadcasts on, through the access point, to the group link of each FC that listens to it;
inbound datagrams come down the vehicle's downlink. The loop polls the medium every tick,
so deliveries are resolved to the 5 ms tick. ``--links none`` bypasses the emulation
(zero-latency pass-through) and ``--api-bypass`` takes the API ports out of it. Each
vehicle's bridge reports its link statistics to the GCS as FORMATION_LINK_STATS (1 Hz,
component 240).
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import selectors
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from firmware_model import modes
from firmware_model.fc.endpoint import (
    MODE_CHECK_PERIOD_S,
    NAVIGATION_CHECK_PERIOD_S,
    TIMESYNC_PERIOD_S,
)
from firmware_model.fc.flight import GUIDANCE_PERIOD_S
from firmware_model.fc.hardware import VerticalMode
from firmware_model.fc.signing_service import LinkPath
from firmware_model.fc.telemetry import DEFAULT_RATES_HZ
from firmware_model.mavlink import dialect
from firmware_model.schedule import ticks_per_period
from sitl.links.medium import BridgeReporter, Delivery, DeliveryKind, WifiMedium
from sitl.mocap.stream import ViconStreamer
from sitl.runtime.clock import SimClock
from sitl.runtime.control import SitlControl
from sitl.runtime.fleet import METRICS_PERIOD_S, Fleet, build_fleet, warm_up_compiled_code
from sitl.runtime.report import MetricWindows, sitl_report
from sitl.runtime.udp import UdpLink
from sitl.runtime.vicon_feed import fleet_poses, vicon_config
from sitl.scenario import LinksSpec, Scenario
from sitl.world.navigation import INTERNAL_VISION_RATE_HZ

log = logging.getLogger(__name__)

TICK_S = 0.005  # world, sensors and estimator: 200 Hz
ENDPOINT_EVERY = 4  # FC services and telemetry: 50 Hz (the fastest stream rate)
NEIGHBOUR_MSG_ID = dialect.MAVLINK_MSG_ID_FORMATION_NEIGHBOUR_STATE
LINK_STATS_PERIOD_S = 1.0  # FORMATION_LINK_STATS from every bridge
MAX_TICKS_PER_RECEIVE = 4  # a late loop still reads its sockets every 20 ms of sim time
EARLY_WALL_S = 0.001  # a wake-up runs ticks up to this far ahead (at least one tick)
SPIN_BELOW_S = 0.0003  # a shorter wait polls the sockets instead of sleeping
MAX_RESOLVE_ROUNDS = 64  # deliveries -> replies -> deliveries within one tick
LINKS_SEED_TAG = 0x4C494E4B  # "LINK": the medium's random stream, apart from the fleet's
VICON_SEED_TAG = 0x5649434F  # "VICO": the mocap noise and dropouts
KILLED_FALL_MPS = 5.0  # a vehicle whose power is cut drops to the floor this fast


@dataclass(frozen=True)
class PortConfig:
    """Where the SITL listens and sends."""

    host: str = "127.0.0.1"
    gcs_host: str = "127.0.0.1"
    gcs_port: int = 14550
    api_base: int = 14540
    local_base: int = 18570

    def check(self, vehicles: int) -> None:
        api = range(self.api_base, self.api_base + vehicles)
        local = range(self.local_base, self.local_base + vehicles)
        if self.gcs_port in api or self.gcs_port in local:
            raise ValueError(
                f"ports: the GCS port {self.gcs_port} lies inside the vehicles' ports "
                f"(API {api.start}-{api.stop - 1}, link {local.start}-{local.stop - 1}); "
                "move --api-base or --local-base"
            )
        if set(api) & set(local):
            raise ValueError("ports: API and GCS-link port ranges overlap")
        if api.stop > 65536 or local.stop > 65536:
            raise ValueError("ports: port range exceeds 65535")


@dataclass(frozen=True)
class SitlConfig:
    """Everything ``formation sitl`` needs."""

    scenario: Scenario
    flash_dir: Path
    vehicles: int = 5
    speed: float = 1.0
    seed: int = 0
    ports: PortConfig = field(default_factory=PortConfig)
    vision: str = "internal"  # "internal": the SITL feeds mocap fixes; "mavlink": from the GCS
    duration_s: float | None = None
    metrics_path: Path | None = None
    start_at_s: float | None = None  # arm and start the mission by itself at this time
    links_bypass: bool = False  # --links none: no link emulation (zero-latency pass-through)
    api_bypass: bool = False  # API-port traffic skips the medium (the GCS link still uses it)
    metrics_from_s: float | None = None  # also report metrics accumulated from this time
    vicon_host: str = "127.0.0.1"
    vicon_port: int | None = None  # the Vicon Object Stream goes here at 120 Hz; None: off
    control_port: int | None = None  # the SITL control channel (sitl/runtime/control.py); None: off
    vicon_source_port: int = 0  # the Vicon stream's local port (0: any free one)
    truth_metrics: bool = True  # sample the truth metrics (the CLI: only for --metrics-json)
    first_vehicle: int = 0  # a worker of a larger fleet (sitl/runtime/workers.py): its first index
    fleet_vehicles: int | None = None  # that fleet's size (None: this SITL is the fleet)

    @property
    def first_sysid(self) -> int:
        return self.first_vehicle + 1

    @property
    def total_vehicles(self) -> int:
        return self.fleet_vehicles if self.fleet_vehicles is not None else self.vehicles


def _is_loopback(host: str) -> bool:
    return host == "localhost" or host.startswith("127.")


def message_id(packet: bytes) -> int:
    """The message id of one MAVLink 2 packet (-1 for anything else)."""
    if len(packet) >= 10 and packet[0] == 0xFD:
        return packet[7] | packet[8] << 8 | packet[9] << 16
    return -1


def check_loop_rates() -> None:
    """Every periodic job of the loop is a whole number of its ticks (ValueError naming the
    job otherwise): the world's at the 200 Hz tick, the FCs' at their endpoints' 50 Hz."""
    endpoint_s = TICK_S * ENDPOINT_EVERY
    jobs = [
        ("the truth metrics", METRICS_PERIOD_S, TICK_S),
        ("the FC guidance", GUIDANCE_PERIOD_S, TICK_S),
        ("the emulated vision fixes", 1.0 / INTERNAL_VISION_RATE_HZ, TICK_S),
        ("the bridges' link reports", LINK_STATS_PERIOD_S, TICK_S),
        ("the FC mode checks", MODE_CHECK_PERIOD_S, endpoint_s),
        ("the FC navigation checks", NAVIGATION_CHECK_PERIOD_S, endpoint_s),
        ("the FC TIMESYNC requests", TIMESYNC_PERIOD_S, endpoint_s),
    ]
    for msg_id, rate_hz in DEFAULT_RATES_HZ.items():
        jobs.append((f"the FC stream of message {msg_id}", 1.0 / rate_hz, endpoint_s))
    for what, period_s, tick_s in jobs:
        ticks_per_period(period_s, tick_s, what)


class Sitl:
    """The running SITL: fleet, clock and sockets."""

    def __init__(self, config: SitlConfig) -> None:
        check_loop_rates()
        config.ports.check(config.total_vehicles)
        if config.first_vehicle + config.vehicles > config.total_vehicles:
            raise ValueError(
                f"vehicles {config.first_sysid}-{config.first_vehicle + config.vehicles} "
                f"lie outside the fleet of {config.total_vehicles}"
            )
        if config.vicon_port is not None and not 1 <= config.vicon_port <= 65535:
            raise ValueError(f"vicon_port must be a UDP port 1-65535, got {config.vicon_port}")
        if (
            config.vicon_port is not None
            and _is_loopback(config.ports.host)
            and not _is_loopback(config.vicon_host)
        ):
            raise ValueError(
                f"vicon_host {config.vicon_host} is not on loopback, but the Vicon sender binds "
                f"the SITL's host {config.ports.host}: pass --host with an address that reaches it"
            )
        self.config = config
        warm_up_compiled_code(config.scenario)
        self.fleet: Fleet = build_fleet(
            config.scenario,
            config.vehicles,
            config.flash_dir,
            np.random.default_rng(config.seed),
            internal_vision=config.vision == "internal",
            first_index=config.first_vehicle,
        )
        self.fleet.measure_truth = config.truth_metrics
        self._listeners = self.fleet.listeners()
        self.medium = build_medium(
            config.scenario.links,
            self._listeners,
            config.seed,
            bypass=config.links_bypass,
            first_sysid=config.first_sysid,
            fleet_vehicles=config.total_vehicles,
        )
        first, total = config.first_vehicle, config.total_vehicles
        self._reporters = (  # the bridges' reports, spread over the second (fleet-wide)
            []
            if config.links_bypass
            else [
                BridgeReporter(
                    i, first + i + 1, LINK_STATS_PERIOD_S, LINK_STATS_PERIOD_S * (first + i) / total
                )
                for i in range(config.vehicles)
            ]
        )
        self.windows = MetricWindows(
            self.fleet,
            self.medium,
            self._listeners,
            first_sysid=config.first_sysid,
            from_s=config.metrics_from_s,
        )
        self.selector = selectors.DefaultSelector()
        self.links: list[tuple[UdpLink, UdpLink]] = []
        self.vicon: ViconStreamer | None = None
        self.control: SitlControl | None = None
        ports = config.ports
        try:
            if config.vicon_port is not None:
                self.vicon = ViconStreamer(
                    config.vicon_host,
                    config.vicon_port,
                    np.random.default_rng([VICON_SEED_TAG, config.seed]),
                    vicon_config(config.scenario.vicon),
                    bind_host=ports.host,
                    source_port=config.vicon_source_port,
                )
            for index in range(config.vehicles):
                slot = config.first_vehicle + index  # the port scheme is the whole fleet's
                api = UdpLink.bind(f"vehicle {slot + 1} API", ports.host, ports.api_base + slot)
                gcs = UdpLink.bind(
                    f"vehicle {slot + 1} GCS link",
                    ports.host,
                    ports.local_base + slot,
                    fixed_peer=(ports.gcs_host, ports.gcs_port),
                )
                self.links.append((api, gcs))
                self.selector.register(api.sock, selectors.EVENT_READ, (index, api, True))
                self.selector.register(gcs.sock, selectors.EVENT_READ, (index, gcs, False))
            if config.control_port is not None:
                self.control = SitlControl(self, ports.host, config.control_port)
                self.selector.register(self.control.sock, selectors.EVENT_READ, None)
        except OSError:
            self.close()
            raise
        self.restart_clock()  # after the set-up: t = 0 is now
        self.stop_event = threading.Event()
        self._autostart_at = config.start_at_s  # (None once done)

    def restart_clock(self) -> None:
        """Simulated time 0 is now (before the first tick: workers start together)."""
        self.clock = SimClock(TICK_S, self.config.speed)

    # ------------------------------------------------------------------ routing

    def _emit(self, index: int, packets: list[bytes]) -> None:
        """Packets FC ``index`` writes now: into its uplink (and to its API port if bypassed)."""
        if index in self.fleet.powered_off:  # (a dead bridge sends nothing)
            return
        now = self.clock.now_s
        api = self.links[index][0]
        bypass_api = self.config.api_bypass
        for packet in packets:
            if bypass_api:
                api.send(packet)
            self.medium.from_fc(index, now, packet, message_id(packet) == NEIGHBOUR_MSG_ID)

    def _resolve(self, now_s: float) -> None:
        """Hand out every delivery due by ``now_s``, and those the replies make due too."""
        for _ in range(MAX_RESOLVE_ROUNDS):
            deliveries = self.medium.poll(now_s)
            if not deliveries:
                return
            for delivery in deliveries:
                self._dispatch(delivery, now_s)
        log.warning("t=%.3f: deliveries still due after %d rounds", now_s, MAX_RESOLVE_ROUNDS)

    def _dispatch(self, delivery: Delivery, now_s: float) -> None:
        index = delivery.index
        if delivery.kind is DeliveryKind.TO_EDGE:
            api, gcs = self.links[index]
            if not self.config.api_bypass:
                api.send(delivery.data)
            gcs.send(delivery.data)
            return
        if index in self.fleet.powered_off:  # nobody there to read it
            return
        endpoint = self.fleet.units[index].endpoint
        path = LinkPath.UNICAST if delivery.kind is DeliveryKind.TO_FC else LinkPath.NEIGHBOUR
        self._emit(index, endpoint.handle_datagram(delivery.data, now_s, path, delivery.t_s))

    def _receive(self, timeout_s: float) -> None:
        now = self.clock.now_s
        for key, _ in self.selector.select(timeout=max(0.0, timeout_s)):
            if key.data is None and self.control is not None:  # the control channel
                self.control.handle()
                continue
            index, link, is_api = key.data
            if is_api and self.config.api_bypass:
                if index in self.fleet.powered_off:
                    link.receive()  # (read and dropped: the FC is off)
                    continue
                endpoint = self.fleet.units[index].endpoint
                for data in link.receive():
                    arrival = self.clock.precise_now_s()
                    self._emit(index, endpoint.handle_datagram(data, now, arrival_s=arrival))
            else:
                for data in link.receive():
                    self.medium.to_fc(index, now, data)
        self._resolve(now)

    # ------------------------------------------------------------------ loop

    def step(self) -> None:
        """One simulated tick of the whole fleet."""
        now = self.clock.advance()
        self.fleet.advance(now, TICK_S)
        if self.vicon is not None:
            self.vicon.tick(now, fleet_poses(self.fleet.units))
        if self.config.truth_metrics:
            self.windows.advance(now)
        if self._autostart_at is not None and now >= self._autostart_at:
            self._autostart_at = None
            self._autostart(now)
        self._resolve(now)  # what the medium delivers in this tick
        phase = (self.clock.ticks - self.config.first_vehicle) % ENDPOINT_EVERY
        units = self.fleet.units
        off = self.fleet.powered_off
        each = self.medium.delivers_at_once  # (zero-delay links deliver within the tick:
        # resolve after each FC, so the next one's tick sees it; else nothing sent now is
        # due now, and one resolve after all FCs and reports finds everything)
        emitted = False
        for index in range(phase, len(units), ENDPOINT_EVERY):  # spread the FCs (fleet-wide)
            if off and index in off:
                continue
            packets = units[index].endpoint.tick(now)
            if packets:
                self._emit(index, packets)
                emitted = True
                if each:
                    self._resolve(now)
        for reporter in self._reporters:
            if reporter.due(now) and reporter.index not in off:
                stats = self.medium.stats(reporter.index)
                self._emit(reporter.index, reporter.packets(now, *stats))
                emitted = True
                if each:
                    self._resolve(now)
        if emitted and not each:
            self._resolve(now)

    # ------------------------------------------------------------------ faults

    def kill_vehicle(self, index: int) -> None:
        """Cut vehicle ``index``'s power: its FC and bridge stop (no ticks, nothing in or
        out), it disarms and drops to the floor at ``KILLED_FALL_MPS``; its flash stays."""
        if index in self.fleet.powered_off:
            raise ValueError(f"vehicle {self.config.first_sysid + index} is already off")
        unit = self.fleet.units[index]
        unit.flight.request_arm(False, self.clock.now_s)  # (the airframe's phase: idle)
        unit.body.set_motion(False, VerticalMode.LAND, 0.0, KILLED_FALL_MPS)
        self.fleet.powered_off.add(index)

    def restart_vehicle(self, index: int) -> None:
        """Power vehicle ``index`` on again: its FC boots from the flash it left."""
        if index not in self.fleet.powered_off:
            raise ValueError(f"vehicle {self.config.first_sysid + index} is not off")
        self.fleet.powered_off.discard(index)
        self.fleet.units[index].endpoint.reboot(self.clock.now_s)

    def freeze(self, frozen: bool) -> None:
        """Stop (``frozen``) or restart simulated time; the sockets are still served."""
        (self.clock.hold if frozen else self.clock.release)()

    def _autostart(self, now_s: float) -> None:
        """Arm and start every FC, exactly as ARM_DISARM and MISSION_START would."""
        for unit in self.fleet.units:
            fc = unit.endpoint
            for event in (
                modes.Arm(fc.estimator_healthy(now_s)),
                modes.StartMission(fc.default_takeoff_alt_m()),
            ):
                outcome = fc.apply_mode_event(event, now_s)
                if not outcome.accepted:
                    log.warning("autostart FC %d: %s", fc.sysid, outcome.reason)

    def run(self) -> None:
        """Run until ``stop_event`` is set or the configured duration has elapsed.

        With the ticks that are due the loop also runs the next ones early: one tick at up
        to 5x, as many as fit in ``EARLY_WALL_S`` of wall time above (2 at 10x, 4 at 20x;
        never more than ``MAX_TICKS_PER_RECEIVE`` in all). In a VM a wake-up costs about
        0.1 ms of CPU and leaves the caches cold: at 1x this halves the wake-ups, and at 20x,
        where a tick's period is 0.25 ms, it keeps the loop from sleeping between ticks. No
        tick runs later than it would have. A wait shorter than ``SPIN_BELOW_S`` polls the
        sockets instead of sleeping (the wake-up would cost more and might come late).
        """
        duration = self.config.duration_s
        clock = self.clock
        early = max(1, int(EARLY_WALL_S * clock.speed / TICK_S + 1e-9))
        while not self.stop_event.is_set():
            wait_s = clock.seconds_until_next()
            self._receive(0.0 if wait_s < SPIN_BELOW_S else min(wait_s, 0.02))
            due = min(clock.due_ticks(), MAX_TICKS_PER_RECEIVE)
            for _ in range(min(due + early, MAX_TICKS_PER_RECEIVE) if due else 0):
                self.step()
                if duration is not None and clock.now_s >= duration:
                    self.stop_event.set()
                    break

    def close(self) -> None:
        """Close every socket (nothing stays bound) and write the metrics if asked."""
        path = self.config.metrics_path
        report = self.report() if path is not None and hasattr(self, "clock") else None
        for api, gcs in self.links:
            for link in (api, gcs):
                with contextlib.suppress(KeyError, ValueError):
                    self.selector.unregister(link.sock)
                link.close()
        self.links = []
        if self.control is not None:
            with contextlib.suppress(KeyError, ValueError):
                self.selector.unregister(self.control.sock)
            self.control.close()
        self.selector.close()
        if self.vicon is not None:
            self.vicon.close()
        if path is not None and report is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(report, indent=2))

    def report(self) -> dict:
        """Truth metrics of the formation plus the loop's timing and link counters."""
        return sitl_report(self)


def freeze_setup_objects() -> None:
    """Take everything built so far out of the garbage collector's sight (``gc.freeze``).

    numba, pymavlink and the scenario leave hundreds of thousands of long-lived objects; a
    full collection walks them all, 40-70 ms on this project's machines (measured with
    ``gc.callbacks``), which is a burst of missed deadlines at any speed. Frozen, they are
    never walked again; what the loop allocates later is collected as usual. For a process
    that runs one SITL (the CLI, a worker): its objects stay frozen until the process ends.
    """
    gc.collect()
    gc.freeze()


def build_medium(
    links: LinksSpec,
    listeners: list[list[int]],
    seed: int,
    bypass: bool = False,
    first_sysid: int = 1,
    fleet_vehicles: int | None = None,
) -> WifiMedium:
    """The Wi-Fi medium of a fleet: each vehicle's profile, the partitions, a seeded stream.

    The vehicles are ``first_sysid`` on, of a fleet of ``fleet_vehicles`` (default: these):
    a worker's part of a larger fleet is one Wi-Fi cell of its own, with its own stream.
    """
    vehicles = len(listeners)
    total = fleet_vehicles if fleet_vehicles is not None else vehicles
    for sysid in links.vehicles:
        if sysid > total:
            raise ValueError(f"links.vehicles.{sysid}: no such vehicle (1..{total})")
    if bypass:
        medium = WifiMedium(None, listeners, bypass=True)
    else:
        profiles = [links.profile_for(first_sysid + i) for i in range(vehicles)]
        stream = [LINKS_SEED_TAG, seed, links.seed_offset]
        if first_sysid > 1:
            stream.append(first_sysid)
        medium = WifiMedium(profiles, listeners, np.random.default_rng(stream))
    for k, (sysid, start, end) in enumerate(links.partitions, start=1):
        if sysid > total:
            raise ValueError(f"links.partitions.{k}: no vehicle {sysid} (1..{total})")
        if first_sysid <= sysid < first_sysid + vehicles:
            medium.partition(sysid - first_sysid, start, end)
    return medium


class Stoppable(Protocol):
    """What a signal stops: a ``Sitl`` or ``sitl.runtime.workers.SitlWorkers``."""

    stop_event: threading.Event


def install_signal_handlers(sitl: Stoppable) -> None:
    """SIGINT and SIGTERM stop the loop (a ``Sitl`` or its workers) cleanly."""

    def handler(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        sitl.stop_event.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
